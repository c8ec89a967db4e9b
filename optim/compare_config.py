"""Configuration of a comparison: :class:`CompareConfig`, its TOML form, and the optimizer sections.

A compare TOML file holds the :class:`CompareConfig` fields at its top level (``optimizers``, ``creatures``,
``tasks``, ``seeds``, ``budget``, ``seconds``, ...), a ``[controllers]`` table (optimizer = controller
kind) and one section per optimizer, named by registry name (``[ga]``, ``["nlopt:LN_BOBYQA"]``) or by
family (``[nlopt]``: every NLopt algorithm; an algorithm's own section wins key by key). Unknown keys
are errors that list the allowed ones. A ``generations``/``iterations`` field a section leaves out is set
to the budget, so that the budget, not the optimizer's own count, ends every run.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

from crawlies.creatures.limits import LIMITS, check_count, check_fields, check_number
from crawlies.creatures.textfile import load_toml_file

#: Optimizers whose genome is an op-code program by default (all others: the CPG vector).
OPCODE_OPTIMIZERS = ("ga", "hybrid")
#: Optimizer families: a section of this name configures every ``<family>:<name>`` optimizer.
FAMILIES = ("nlopt",)
#: Fields filled with the budget when a section leaves them out.
_COUNT_FIELDS = ("generations", "iterations")


@dataclass(frozen=True)
class CompareConfig:
    """One comparison.

    Attributes:
        optimizers: Registry names (``crawlies.optim.OPTIMIZERS``), e.g. ``"ga"``, ``"nlopt:LN_BOBYQA"``.
        creatures: Built-in names or creature files.
        tasks: Task names (``walk``, ``walk-efficient``, ``jump``, ``climb``, ``reach``), each with optional
            ``:key=value`` options (:meth:`crawlies.kernels.tasks.Task.parse`: ``walk:robust_copies=4``,
            ``walk:loop_weight=40``).
        seeds: One run per seed of every optimizer × creature × task. ``summary.md`` tests each lead by ranks
            (:func:`~crawlies.optim.compare_summary.rank_test`); below 4 seeds none can reach p < 0.05.
        budget: Rollouts per run (a backward pass counts as one).
        seconds: Evaluation duration [s].
        checkpoints: Budget checkpoints per run in ``results.csv`` (evenly spaced, the last at the budget).
        target: Fitness whose first crossing ``summary.md`` reports (``None``: per creature × task, the
            GA's median best fitness at the budget, or all optimizers' median when no GA ran).
        device: Warp device (``None``: CUDA when present).
        workers: Runs at once (separate processes on the CPU; each evaluator then uses one thread).
        video: Render ``best_grid.mp4``.
        video_seconds: Seconds of each best run to show (``None``: ``seconds``).
        checkpoint_seconds: A run in progress saves a checkpoint this often [s] (0: never).
        robustness_copies: Each finished run's best genome is re-scored this many times with every continuous
            parameter nudged by relative noise ``robustness_sigma`` (``crawlies replay --perturb``); the
            summary reports the median, so a best that rides on chaotic contact dynamics shows (0: skip).
        robustness_sigma: The nudge's relative size.
        controllers: Optimizer name -> controller kind (``opcodes``, ``trees``, ``cpg``), overriding the default.
        sections: Optimizer name or family -> its config fields (the TOML sections).
    """

    optimizers: tuple[str, ...] = ("ga", "cmaes", "nlopt:LN_BOBYQA", "nlopt:GN_CRS2_LM")
    creatures: tuple[str, ...] = ("quadruped-2d",)
    tasks: tuple[str, ...] = ("walk",)
    seeds: tuple[int, ...] = (0, 1, 2)
    budget: int = 2000
    seconds: float = 10.0
    checkpoints: int = 20
    target: float | None = None
    device: str | None = None
    workers: int = 1
    video: bool = True
    video_seconds: float | None = None
    checkpoint_seconds: float = 60.0
    robustness_copies: int = 31
    robustness_sigma: float = 1e-6
    controllers: Mapping[str, str] = field(default_factory=dict)
    sections: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from crawlies.kernels.tasks import TASK_NAMES, Task
        from crawlies.optim import OPTIMIZERS, check_controller
        from crawlies.optim.genomes import CONTROLLER_KINDS

        def fail(name: str, expected: str) -> None:
            raise ValueError(f"compare: {name}: expected {expected}, got {getattr(self, name)!r}")

        for name in ("optimizers", "creatures", "tasks", "seeds"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or not v or len(set(v)) != len(v):
                fail(name, "a non-empty list without repeats")
        unknown = [o for o in self.optimizers if o not in OPTIMIZERS]
        if unknown:
            raise ValueError(f"compare: optimizers: unknown {unknown}; allowed: {sorted(OPTIMIZERS)}")
        if not all(isinstance(c, str) and c for c in self.creatures):
            fail("creatures", "built-in names or creature file paths")
        for t in self.tasks:
            try:
                Task.parse(t)
            except ValueError as exc:
                raise ValueError(f"compare: tasks: expected names among {TASK_NAMES}, each with optional "
                                 f":key=value options (e.g. walk:robust_copies=4): {exc}") from None
        if not all(_is_int(s) and s >= 0 for s in self.seeds):
            fail("seeds", "integers >= 0")
        for name, low in (("budget", 1), ("checkpoints", 1), ("workers", 1)):
            if not _is_int(getattr(self, name)) or getattr(self, name) < low:
                fail(name, f"an integer >= {low}")
        for name in ("seconds", "video_seconds", "checkpoint_seconds"):
            v = getattr(self, name)
            if v is None and name == "video_seconds":
                continue
            positive = name != "checkpoint_seconds"
            if not _is_number(v) or not math.isfinite(v) or v < 0 or (positive and v == 0):
                fail(name, "a positive duration [s]" if positive else "a duration >= 0 [s]")
        if not _is_int(self.robustness_copies) or self.robustness_copies < 0:
            fail("robustness_copies", "an integer >= 0")
        sigma = self.robustness_sigma
        if not _is_number(sigma) or not math.isfinite(sigma) or sigma < 0:
            fail("robustness_sigma", "a finite relative size >= 0")
        if self.target is not None and not (_is_number(self.target) and math.isfinite(self.target)):
            fail("target", "a finite fitness or None")
        if self.device is not None and not isinstance(self.device, str):
            fail("device", "a device name such as 'cpu' or 'cuda:0'")
        if not isinstance(self.video, bool):
            fail("video", "true or false")
        for name, kind in self.controllers.items():
            if name not in OPTIMIZERS or kind not in CONTROLLER_KINDS:
                raise ValueError(
                    f"compare: controllers: {name} = {kind!r}: expected a registered optimizer and one of "
                    f"{CONTROLLER_KINDS}"
                )
            try:
                check_controller(name, kind)
            except ValueError as exc:
                raise ValueError(f"compare: controllers: {name} = {kind!r}: {exc}") from exc
        allowed = sorted({*OPTIMIZERS, *FAMILIES})
        for name, table in self.sections.items():
            if name not in allowed:
                raise ValueError(f"compare: optimizer section [{name}]: unknown; allowed: {allowed}")
            if not isinstance(table, Mapping):
                raise ValueError(f"compare: [{name}]: expected a table, got {table!r}")
        self._check_limits()
        for name in self.optimizers:  # validates every section that applies, and its counts' limits
            check_fields(optimizer_config(self, name), source=f"compare: [{name}]")

    def _check_limits(self) -> None:
        """Refuse sizes past :data:`~crawlies.creatures.limits.LIMITS` before any run is planned or started."""
        check_count(len(self.seeds), name="compare: seeds", limit=LIMITS.seeds)
        for name, limit in (("budget", LIMITS.budget), ("checkpoints", LIMITS.checkpoints),
                            ("workers", LIMITS.workers), ("robustness_copies", LIMITS.perturb)):
            check_count(getattr(self, name), name=f"compare: {name}", limit=limit, minimum=0)
        for name in ("seconds", "video_seconds"):
            if getattr(self, name) is not None:
                check_number(getattr(self, name), name=f"compare: {name}", limit=LIMITS.seconds)

    def controller_of(self, optimizer: str) -> str:
        """The controller kind (genome) ``optimizer`` evolves in this comparison."""
        if optimizer in self.controllers:
            return self.controllers[optimizer]
        return "opcodes" if optimizer in OPCODE_OPTIMIZERS else "cpg"

    def to_dict(self) -> dict[str, Any]:
        return {f.name: plain(getattr(self, f.name)) for f in fields(self)}


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def plain(value: Any) -> Any:
    """Mappings, tuples and lists as plain dicts and lists (JSON- and TOML-ready)."""
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [plain(v) for v in value]
    return value


# -- configuration ----------------------------------------------------------------------------------------
LIST_KEYS = ("optimizers", "creatures", "tasks", "seeds")


def top_level_keys() -> list[str]:
    """Keys a compare TOML file may hold at its top level (besides optimizer sections)."""
    return [f.name for f in fields(CompareConfig) if f.name != "sections"]


def load_compare_config(path: str | os.PathLike[str], overrides: Mapping[str, Any] | None = None) -> CompareConfig:
    """A :class:`CompareConfig` from a TOML file, with ``overrides`` (``None`` values ignored) on top.

    Raises:
        ValueError: not a regular file within ``LIMITS.file_bytes`` (``/dev/zero``, a FIFO), invalid TOML, an
            unknown key (the message lists the allowed ones) or a bad value, naming the file.
    """
    path = Path(path)
    table = load_toml_file(path)  # read as every data file is: bounded, never blocking
    try:
        return config_from_table(table, overrides)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def config_from_table(table: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> CompareConfig:
    """A :class:`CompareConfig` from a parsed TOML table plus ``overrides`` (keyword names, ``None`` skipped)."""
    from crawlies.optim import OPTIMIZERS

    top = top_level_keys()
    sections = sorted({*OPTIMIZERS, *FAMILIES})
    unknown = sorted(set(table) - set(top) - set(sections))
    if unknown:
        raise ValueError(f"unknown key(s) {unknown}; allowed: {top} and optimizer sections {sections}")
    values: dict[str, Any] = {k: table[k] for k in top if k in table}
    values["sections"] = {k: dict(table[k]) if isinstance(table[k], Mapping) else table[k] for k in sections
                          if k in table}
    for key, value in (overrides or {}).items():
        if value is None:
            continue
        if key not in top and key != "sections":
            raise ValueError(f"unknown key {key!r}; allowed: {top}")
        values[key] = value
    for key in LIST_KEYS:
        if key in values:
            v = values[key]
            values[key] = tuple(v) if isinstance(v, (list, tuple)) else v
    if "controllers" in values and not isinstance(values["controllers"], Mapping):
        raise ValueError(f"controllers: expected a table optimizer = controller, got {values['controllers']!r}")
    return CompareConfig(**values)


def optimizer_config(config: CompareConfig, name: str):
    """The config object of optimizer ``name``: its family's section, then its own, with counts set to
    the budget where the sections leave them out."""
    from crawlies.optim import OPTIMIZERS

    config_class, _ = OPTIMIZERS[name]
    table = optimizer_table(config, name)
    return build_dataclass(config_class, table, f"[{name}]")


def optimizer_table(config: CompareConfig, name: str) -> dict[str, Any]:
    """The merged section of ``name`` (family, then own) with the budget fill-ins: plain, JSON-ready data."""
    from crawlies.optim import OPTIMIZERS

    config_class, _ = OPTIMIZERS[name]
    family = name.split(":", 1)[0] if ":" in name else None
    table = {**config.sections.get(family, {}), **config.sections.get(name, {})} if family else dict(
        config.sections.get(name, {}))
    return plain(_fill_counts(config_class, table, config.budget))


def _field_default(f) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return None


def _fill_counts(cls, table: Mapping[str, Any], budget: int) -> dict[str, Any]:
    out = dict(table)
    for f in fields(cls):
        if not f.init:
            continue
        if f.name in _COUNT_FIELDS and f.name not in out:
            out[f.name] = budget
        default = _field_default(f)
        if is_dataclass(default) and any(g.name in _COUNT_FIELDS for g in fields(default)):
            sub = out.get(f.name, {})
            if isinstance(sub, Mapping):
                out[f.name] = _fill_counts(type(default), sub, budget)
    return out


def build_dataclass(cls, table: Any, where: str, *, base: Any = None):
    """``cls(**table)`` (on top of ``base`` when given), nested tables building nested dataclass fields and
    arrays becoming tuples; unknown keys and bad values raise ``ValueError`` naming ``where``."""
    if not isinstance(table, Mapping):
        raise ValueError(f"{where}: expected a table, got {table!r}")
    names = {f.name: f for f in fields(cls) if f.init}
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(names)}")
    kwargs = {}
    for key, value in table.items():
        default = getattr(base, key) if base is not None else _field_default(names[key])
        if is_dataclass(default) and isinstance(value, Mapping):
            value = build_dataclass(type(default), value, f"{where}.{key}", base=default)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[key] = value
    try:
        return replace(base, **kwargs) if base is not None else cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from exc
