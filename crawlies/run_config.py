"""Experiment configuration for ``crawlies evolve``: the resolved :class:`EvolveConfig` (written as a run
directory's ``config.toml``), built from defaults, a TOML file and overrides by :func:`build_config`, and checked
on ``--resume`` by :func:`resume_config`.

Split from :mod:`crawlies.runs` (which re-exports every public name here) to keep each module to one
responsibility. Like it, this module imports only the standard library at import time; the kernels and
optimizers load when a configuration is resolved.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING, Any

from crawlies.creatures.textfile import load_toml_file

if TYPE_CHECKING:
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.tasks import Task
    from crawlies.optim.genomes import CpgConfig, GaitConfig, OpcodeConfig, TreeConfig
    from crawlies.optim.islands import IslandConfig

LOG_COLUMNS = ("generation", "best", "median", "mean", "std", "rollouts", "wall_seconds", "best_body_lengths")
#: Top-level keys of an evolve configuration, with their defaults (``None``: required or automatic).
TOP_LEVEL_DEFAULTS: dict[str, Any] = {
    "creature": None,
    "task": "walk",
    "controller": "opcodes",
    "optimizer": "ga",
    "population": 64,
    "generations": 250,  # GAConfig.generations (a test keeps the two equal)
    "seed": 0,
    "seconds": 10.0,
    "device": None,
}
#: Sections of an evolve configuration besides the optimizers' own (one per registered optimizer).
SECTIONS = ("opcodes", "trees", "cpg", "gait", "sim", "run", "islands")
#: Keys the top level owns, so an optimizer section may not set them. Each goes into the optimizer's config
#: field of the same name, or where the config class's ``EVOLVE_KEYS`` says (a dotted path: the gradient
#: optimizer's ``starts`` and ``iterations``, the hybrid's ``ga.population``).
_SHARED_OPTIMIZER_KEYS = ("population", "generations")
#: What may change when a run is resumed (everything else must match the run directory's config).
RESUMABLE_CHANGES = ("generations", "device")

@dataclass(frozen=True)
class RunOptions:
    """Run-directory settings (the ``[run]`` section).

    Attributes:
        checkpoint_every: Write a checkpoint every this many generations (and after the last).
        keep_checkpoints: Checkpoints kept on disk (older ones are deleted).
        checkpoint_seconds: Also let at least this much wall time [s] pass between two checkpoints (the
            first generation's and the last's are always written): for generations that take milliseconds,
            as on a GPU, where writing every one costs a good part of each. A kill then loses about this
            long at most (and the generation in progress); ``--resume`` still ends exactly as the uninterrupted
            run. ``None``: no time limit.
    """

    checkpoint_every: int = 1
    keep_checkpoints: int = 3
    checkpoint_seconds: float | None = None  # None is left out of config.toml, so older runs' digests stand

    def __post_init__(self) -> None:
        for name in ("checkpoint_every", "keep_checkpoints"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"RunOptions.{name}: expected an integer >= 1, got {v!r}")
        v = self.checkpoint_seconds
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf):
            raise ValueError(f"RunOptions.checkpoint_seconds: expected a number of seconds >= 0, got {v!r}")


@dataclass(frozen=True)
class EvolveConfig:
    """A fully resolved evolve experiment (built by :func:`build_config`; written as ``config.toml``).

    Attributes:
        creature: Built-in name or creature file path (relative paths resolve against ``base_dir``).
        task: What fitness measures.
        controller: ``"opcodes"``, ``"trees"``, ``"cpg"`` or ``"gait"``.
        optimizer: A name registered in ``crawlies.optim.OPTIMIZERS``.
        population: Individuals per generation.
        generations: Generations after the initial population.
        seed: Seed of the optimizer's generator.
        seconds: Evaluation duration [s].
        device: Warp device, ``None`` for automatic (CUDA when present).
        optimizer_config: The optimizer's hyperparameters (its section, e.g. ``[ga]``).
        opcodes, trees, cpg, gait: Genome bounds per controller kind.
        sim: Physics settings.
        run: Run-directory settings.
        islands: Island-model settings (``population`` is then per island); ``None`` for one population.
        base_dir: Directory relative creature paths are resolved against.
    """

    creature: str
    task: Task
    controller: str
    optimizer: str
    population: int
    generations: int
    seed: int
    seconds: float
    device: str | None
    optimizer_config: Any
    opcodes: OpcodeConfig
    trees: TreeConfig
    cpg: CpgConfig
    sim: SimOptions
    run: RunOptions
    islands: IslandConfig | None = None
    gait: GaitConfig = field(default_factory=lambda: _default_gait())
    base_dir: str = field(default=".", compare=False)

    def to_table(self) -> dict[str, Any]:
        """The TOML table (``device`` omitted when automatic)."""
        table: dict[str, Any] = {
            "creature": self.creature,
            "controller": self.controller,
            "optimizer": self.optimizer,
            "population": self.population,
            "generations": self.generations,
            "seed": self.seed,
            "seconds": self.seconds,
        }
        if self.device is not None:
            table["device"] = self.device
        table["task"] = _toml_ready(self.task.to_dict())
        section = asdict(self.optimizer_config)
        for path in _shared_paths(type(self.optimizer_config)).values():
            _pop_path(section, path)
        for name, legacy in getattr(type(self.optimizer_config), "LEGACY_VALUES", {}).items():
            if section.get(name) == legacy:  # fields added later: old runs' tables (and digests) stay as they were
                del section[name]
        table[self.optimizer] = _toml_ready(section)
        for name in ("opcodes", "trees", "cpg", "run"):
            table[name] = _toml_ready(asdict(getattr(self, name)))
        if self.islands is not None:  # only then, so one-population digests are unchanged
            table["islands"] = asdict(self.islands)
        if self.controller == "gait":  # likewise: other runs' digests stay as they were
            gait = asdict(self.gait)
            if not self.gait.contact_feedback:  # and open-loop gait runs' digests (and resumes) too
                del gait["contact_feedback"], gait["max_feedback"], gait["feedback_limit"]
            elif not self.gait.feedback_limit:  # and those of feedback runs from before the limit existed
                del gait["feedback_limit"]
            if not self.gait.stance_warp:  # and those of every run from before the warp existed
                del gait["stance_warp"], gait["max_warp"]
            table["gait"] = _toml_ready(gait)
        table["sim"] = _toml_ready(self.sim.to_dict())
        return table

    def planned_iterations(self) -> int:
        """Batches after the first that the run evaluates: ``generations``, or for an optimizer whose config
        says otherwise (the hybrid's refinement steps) its ``planned_iterations()``, an upper bound where
        an optimizer can stop early."""
        planned = getattr(self.optimizer_config, "planned_iterations", None)
        return planned() if callable(planned) and self.islands is None else self.generations

    def log_columns(self) -> tuple[str, ...]:
        """``log.csv``'s columns: :data:`LOG_COLUMNS`, then an island run's per-island ones."""
        return LOG_COLUMNS + (self.islands.log_columns() if self.islands is not None else ())

    def to_toml(self) -> str:
        import tomli_w

        header = "# crawlies evolve: fully resolved configuration (load it with --config)\n"
        return header + tomli_w.dumps(self.to_table())

    def digest(self) -> str:
        """SHA-256 of everything that shapes the run's results (not ``generations`` or ``device``)."""
        table = {k: v for k, v in self.to_table().items() if k not in RESUMABLE_CHANGES}
        return hashlib.sha256(canonical_json(table).encode()).hexdigest()


def _default_gait() -> GaitConfig:
    from crawlies.optim.genomes import GaitConfig

    return GaitConfig()


def _toml_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _toml_ready(v) for k, v in value.items() if v is not None}
    if isinstance(value, (tuple, list)):
        return [_toml_ready(v) for v in value]
    return value


def canonical_json(value: Any) -> str:
    """The canonical JSON a checkpoint's digest is taken over: sorted keys, no spaces."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


# -- configuration -----------------------------------------------------------------------------------------
def read_config_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a TOML configuration (a regular file within ``LIMITS.file_bytes``, UTF-8, nested at most
    ``LIMITS.nesting_depth`` levels); raises ``ValueError`` naming the file for any problem but a missing file."""
    return load_toml_file(path)


def _allowed_keys(optimizers: Mapping[str, Any]) -> list[str]:
    return [*TOP_LEVEL_DEFAULTS, *sorted(optimizers), *SECTIONS]


#: The sections besides the optimizers' that ``build_config(overrides={"sections": ...})`` may set.
SECTION_OVERRIDES = ("opcodes", "trees", "cpg", "gait", "run")


def build_config(
    table: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    source: str = "<config>",
    base_dir: str | os.PathLike[str] = ".",
) -> EvolveConfig:
    """Defaults, then ``table`` (a parsed config file), then ``overrides`` (function arguments, CLI flags).

    Raises:
        ValueError: an unknown key (the message lists the allowed ones), or a value of the wrong kind,
            naming ``source``, the section and the field.
    """
    from crawlies.optim import OPTIMIZERS

    table = dict(table or {})
    allowed = _allowed_keys(OPTIMIZERS)
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {unknown}; allowed: {allowed}")
    overrides = dict(overrides or {})
    sections = overrides.pop("sections", None) or {}
    for name, given in sections.items():  # tables given as arguments: field by field over the config file's
        section = table.get(name, {})
        if name not in SECTION_OVERRIDES + tuple(OPTIMIZERS) or not isinstance(section, Mapping) \
                or not isinstance(given, Mapping):
            raise ValueError(f"{source}: sections: expected tables among {SECTION_OVERRIDES} or an optimizer's, "
                             f"got [{name}] = {given!r}")
        table[name] = {**section, **given}
    top = _resolve_top_level(table, overrides, source)
    return EvolveConfig(
        creature=top["creature"],
        task=top["task"],
        controller=top["controller"],
        optimizer=top["optimizer"],
        population=top["population"],
        generations=top["generations"],
        seed=top["seed"],
        seconds=float(top["seconds"]),
        device=top["device"],
        base_dir=str(base_dir),
        islands=_resolve_islands(table.get("islands", {}), (overrides or {}).get("islands"), top, source),
        **_resolve_sections(table, top, source),
    )


def _resolve_top_level(table: Mapping[str, Any], overrides: Mapping[str, Any], source: str) -> dict[str, Any]:
    from crawlies.kernels.tasks import Task
    from crawlies.optim import OPTIMIZERS, check_controller
    from crawlies.optim.genomes import CONTROLLER_KINDS

    top = dict(TOP_LEVEL_DEFAULTS)
    top.update({k: v for k, v in table.items() if k in TOP_LEVEL_DEFAULTS})
    top.update({k: v for k, v in overrides.items() if v is not None})
    if top["creature"] is None:
        raise ValueError(f"{source}: creature: expected a built-in name or a creature file, got none")
    if top["device"] == "auto":
        top["device"] = None
    _check_type(source, "creature", top["creature"], str, "a built-in name or a file path")
    for key, choices in (("controller", CONTROLLER_KINDS), ("optimizer", tuple(sorted(OPTIMIZERS)))):
        if top[key] not in choices:
            raise ValueError(f"{source}: {key}: expected one of {choices}, got {top[key]!r}")
    try:
        check_controller(top["optimizer"], top["controller"])
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from exc
    for key in ("population", "generations", "seed"):
        _check_type(source, key, top[key], int, "an integer")
    if top["seed"] < 0:
        raise ValueError(f"{source}: seed: expected an integer >= 0, got {top['seed']!r}")
    _check_type(source, "seconds", top["seconds"], (int, float), "a duration [s]")
    if not (math.isfinite(top["seconds"]) and top["seconds"] > 0):
        raise ValueError(f"{source}: seconds: expected a positive duration [s], got {top['seconds']!r}")
    if top["device"] is not None:
        _check_type(source, "device", top["device"], str, "a device name such as 'cpu' or 'cuda:0'")
    if not isinstance(top["task"], Task):
        if not isinstance(top["task"], (str, dict)):
            raise ValueError(f"{source}: task: expected a task name or a table, got {top['task']!r}")
        top["task"] = _construct(source, "task", Task.from_dict, top["task"])
    return top


def _resolve_sections(table: Mapping[str, Any], top: Mapping[str, Any], source: str) -> dict[str, Any]:
    """The optimizer's config and the ``opcodes``/``trees``/``cpg``/``gait``/``sim``/``run`` sections."""
    from crawlies.kernels.options import SimOptions
    from crawlies.optim import OPTIMIZERS
    from crawlies.optim.compare_config import build_dataclass
    from crawlies.optim.genomes import CpgConfig, OpcodeConfig, TreeConfig

    for name, (config_class, _) in OPTIMIZERS.items():  # unused optimizer sections are validated too
        _check_optimizer_section(source, name, table.get(name, {}), config_class)
    name = top["optimizer"]
    config_class, _ = OPTIMIZERS[name]
    opt_table = dict(table.get(name, {}))
    for key, path in _shared_paths(config_class).items():
        _set_path(opt_table, path, top[key])
    out = {"optimizer_config": build_dataclass(config_class, opt_table, f"{source}: [{name}]")}
    from crawlies.optim.genomes import GaitConfig

    for name, cls in (("opcodes", OpcodeConfig), ("trees", TreeConfig), ("cpg", CpgConfig), ("gait", GaitConfig),
                      ("run", RunOptions)):
        sub = table.get(name, {})
        _check_section(source, name, sub, cls)
        out[name] = _construct(source, name, lambda d, cls=cls: cls(**d), _tuples(cls, sub))
    algorithm = getattr(out["optimizer_config"], "algorithm", None) or top["optimizer"].partition(":")[2]
    gradient_based = top["optimizer"] in ("grad", "hybrid") or str(algorithm).startswith("LD_")
    if top["controller"] == "gait" and out["gait"].contact_feedback and gradient_based:
        raise ValueError(f"{source}: [gait] contact_feedback: a leg held by its foot's contact is not differentiable, "
                         f"so optimizer {top['optimizer']!r} cannot evolve it; use ga, cmaes or a derivative-free "
                         "nlopt algorithm (LN_*, GN_*)")
    if top["controller"] == "gait" and out["gait"].stance_warp and gradient_based:
        raise ValueError(f"{source}: [gait] stance_warp: the warped stride clock has no adjoint yet, so optimizer "
                         f"{top['optimizer']!r} cannot evolve it; use ga, cmaes or a derivative-free nlopt algorithm "
                         "(LN_*, GN_*)")
    sim_table = table.get("sim", {})
    if not isinstance(sim_table, dict):
        raise ValueError(f"{source}: [sim]: expected a table, got {sim_table!r}")
    out["sim"] = _construct(source, "sim", SimOptions.from_dict, sim_table)
    return out


def _resolve_islands(section: Any, given: Mapping[str, Any] | None, top: Mapping[str, Any], source: str):
    """The ``[islands]`` section with ``given`` (non-None values win) on top; ``None`` for one population."""
    from crawlies.optim.islands import IslandConfig

    _check_section(source, "islands", section, IslandConfig)
    merged = {**section, **{k: v for k, v in (given or {}).items() if v is not None}}
    if not merged:
        return None
    if "count" not in merged:
        raise ValueError(f"{source}: [islands]: count: expected the number of islands, got none")
    islands = _construct(source, "islands", lambda d: IslandConfig(**d), merged)
    _construct(source, "islands", lambda c: c.check_run(top["optimizer"], top["population"]), islands)
    return islands if islands.count > 1 else None


def _check_type(source: str, key: str, value: Any, types, expected: str) -> None:
    if isinstance(value, bool) or not isinstance(value, types):
        raise ValueError(f"{source}: {key}: expected {expected}, got {value!r}")


def _shared_paths(config_class) -> dict[str, tuple[str, ...]]:
    """Top-level key -> field path in the optimizer's config (``EVOLVE_KEYS``, else the field of that name)."""
    declared = getattr(config_class, "EVOLVE_KEYS", {})
    return {key: tuple(declared.get(key, key).split(".")) for key in _SHARED_OPTIMIZER_KEYS}


def _set_path(table: dict[str, Any], path: tuple[str, ...], value: Any) -> None:
    """Set ``value`` at ``path`` in ``table``, copying (never mutating) the nested tables on the way."""
    inner = table
    for part in path[:-1]:
        inner[part] = dict(inner.get(part, {}))
        inner = inner[part]
    inner[path[-1]] = value


def _pop_path(table: dict[str, Any], path: tuple[str, ...]) -> None:
    for part in path[:-1]:
        table = table.get(part, {})
    table.pop(path[-1], None)


def _check_optimizer_section(source: str, name: str, table: Any, cls) -> None:
    """An optimizer's section: known keys only, and none of those that the top level sets."""
    paths = _shared_paths(cls)
    if isinstance(table, dict):
        for key, path in paths.items():
            inner: Any = table
            for part in path[:-1]:
                inner = inner.get(part, {}) if isinstance(inner, dict) else {}
            if isinstance(inner, dict) and path[-1] in inner and path != (key,):
                raise ValueError(f"{source}: [{name}]: {'.'.join(path)}: set by the top-level {key} "
                                 f"({', '.join(_SHARED_OPTIMIZER_KEYS)} are top-level keys)")
    _check_section(source, name, table, cls, exclude=[p[0] for p in paths.values() if len(p) == 1])


def _check_section(source: str, name: str, table: Any, cls, *, exclude: Sequence[str] = ()) -> None:
    if not isinstance(table, dict):
        raise ValueError(f"{source}: [{name}]: expected a table, got {table!r}")
    allowed = [f.name for f in fields(cls) if f.init and f.name not in exclude]
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        hint = f" ({', '.join(exclude)} are top-level keys)" if set(unknown) & set(exclude) else ""
        raise ValueError(f"{source}: [{name}]: unknown key(s) {unknown}{hint}; allowed: {allowed}")


def _tuples(cls, table: Mapping[str, Any]) -> dict[str, Any]:
    # TOML has arrays, the frozen configs have tuples.
    out = dict(table)
    for f in fields(cls):
        if f.name in out and isinstance(out[f.name], list) and "tuple" in str(f.type):
            out[f.name] = tuple(out[f.name])
    return out


def _construct(source: str, section: str, factory, data):
    try:
        return factory(data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: [{section}]: {exc}") from exc


def resume_config(stored: EvolveConfig, overrides: Mapping[str, Any], *, source: str) -> EvolveConfig:
    """The stored run config with ``overrides`` applied: only :data:`RESUMABLE_CHANGES` may differ."""
    from dataclasses import replace

    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        if value is None:
            continue
        if key == "sections":
            for section, table in value.items():
                held = stored.optimizer_config if section == stored.optimizer else \
                    getattr(stored, section) if section in SECTION_OVERRIDES else None
                if held is None:
                    raise ValueError(f"{source}: sections: [{section}] is not a section of this run (its optimizer's "
                                     f"[{stored.optimizer}] or one of {SECTION_OVERRIDES})")
                for name, given in table.items():
                    current = getattr(held, name, None)
                    if given != current:
                        raise ValueError(f"{source}: [{section}] {name}: the run was started with {current!r}, got "
                                         f"{given!r} (only {', '.join(RESUMABLE_CHANGES)} may change on --resume)")
            continue
        current = getattr(stored, key)
        if key == "islands":
            base = asdict(current) if current is not None else {}
            value = _resolve_islands(base, value, {"optimizer": stored.optimizer, "population": stored.population},
                                     source)
        if key == "task" and not isinstance(value, type(current)):
            from crawlies.kernels.tasks import Task

            value = Task.from_dict(value)
        if key in RESUMABLE_CHANGES:
            changes[key] = value
        elif value != current:
            raise ValueError(
                f"{source}: {key}: the run was started with {current!r}, got {value!r} "
                f"(only {', '.join(RESUMABLE_CHANGES)} may change on --resume)"
            )
    if "generations" in changes:
        from crawlies.optim.compare_config import build_dataclass

        path = _shared_paths(type(stored.optimizer_config))["generations"]
        update: dict[str, Any] = {}
        _set_path(update, path, changes["generations"])
        changes["optimizer_config"] = build_dataclass(type(stored.optimizer_config), update,
                                                      f"{source}: [{stored.optimizer}]", base=stored.optimizer_config)
    return replace(stored, **changes)
