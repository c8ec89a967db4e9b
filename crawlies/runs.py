"""Run directories and experiment configuration for ``crawlies evolve``.

A run directory holds::

    config.toml              the fully resolved configuration (loadable with --config)
    creature.toml            the creature, when it is not a built-in
    log.csv                  one row per generation
    trace.jsonl              the run's trace: one line per generation, the canonical JSON of its record
    best.json                the best genome so far, with everything needed to replay it
    checkpoints/gen_XXXX.json  the newest few checkpoints, written atomically

Checkpoint files are ``{"format_version", "kind": "crawlies-checkpoint", "sha256", "payload"}``; the
SHA-256 is over the canonical JSON of ``payload`` (sorted keys, no spaces), so a truncated or altered
file is detected. Since format version 2 a checkpoint does not repeat the trace: its ``run`` holds
``trace_count`` (generations so far) and ``trace_sha256`` (the SHA-256 of ``trace.jsonl``'s first
``trace_count`` lines), so its size stays the same however long the run (a version-1 checkpoint held the
whole trace and still reads). This module imports only the standard library at import time (``import crawlies``
stays fast); the kernels and optimizers load when a configuration is resolved.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crawlies.creatures.format import temp_file_beside

if TYPE_CHECKING:
    from crawlies.kernels.controllers import CpgConfig, OpcodeConfig, TreeConfig
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.tasks import Task
    from crawlies.optim.base import IterationRecord
    from crawlies.optim.islands import IslandConfig

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT_VERSION = 2
#: Checkpoint format versions :meth:`RunDirectory.read_checkpoint` reads (1: the trace inside the checkpoint).
READABLE_CHECKPOINT_VERSIONS = (1, 2)
BEST_FORMAT_VERSION = 1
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
SECTIONS = ("opcodes", "trees", "cpg", "sim", "run", "islands")
#: Keys the top level owns, so an optimizer section may not set them. Each goes into the optimizer's config
#: field of the same name, or where the config class's ``EVOLVE_KEYS`` says (a dotted path: the gradient
#: optimizer's ``starts`` and ``iterations``, the hybrid's ``ga.population``).
_SHARED_OPTIMIZER_KEYS = ("population", "generations")
#: What may change when a run is resumed (everything else must match the run directory's config).
RESUMABLE_CHANGES = ("generations", "device")
_CHECKPOINT_NAME = re.compile(r"^gen_(\d{4,})\.json$")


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
        controller: ``"opcodes"``, ``"trees"`` or ``"cpg"``.
        optimizer: A name registered in ``crawlies.optim.OPTIMIZERS``.
        population: Individuals per generation.
        generations: Generations after the initial population.
        seed: Seed of the optimizer's generator.
        seconds: Evaluation duration [s].
        device: Warp device, ``None`` for automatic (CUDA when present).
        optimizer_config: The optimizer's hyperparameters (its section, e.g. ``[ga]``).
        opcodes, trees, cpg: Genome bounds per controller kind.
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
        table[self.optimizer] = _toml_ready(section)
        for name in ("opcodes", "trees", "cpg", "run"):
            table[name] = _toml_ready(asdict(getattr(self, name)))
        if self.islands is not None:  # only then, so one-population digests are unchanged
            table["islands"] = asdict(self.islands)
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


def _toml_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _toml_ready(v) for k, v in value.items() if v is not None}
    if isinstance(value, (tuple, list)):
        return [_toml_ready(v) for v in value]
    return value


def canonical_json(value: Any) -> str:
    """The canonical JSON a checkpoint's digest is taken over: sorted keys, no spaces."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def trace_line(record: IterationRecord) -> str:
    """One generation's line of ``trace.jsonl``: the canonical JSON of its record (no newline)."""
    return canonical_json(record.to_dict())


def trace_text(lines: Sequence[str]) -> str:
    """``trace.jsonl``'s text for these lines (each ended by a newline): what is written, appended and hashed."""
    return "".join(line + "\n" for line in lines)


def checkpoint_text(payload: Mapping[str, Any], *, format_version: int = CHECKPOINT_FORMAT_VERSION) -> str:
    """A checkpoint file's text for ``payload``.

    The payload is written in the canonical form its digest is taken over: encoded once, not twice (a
    256-genome checkpoint is ~100 kB of JSON, a noticeable part of a GPU generation)."""
    canonical = canonical_json(payload)
    head = json.dumps({
        "format_version": format_version,
        "kind": "crawlies-checkpoint",
        "sha256": hashlib.sha256(canonical.encode()).hexdigest(),
    })
    return f'{head[:-1]}, "payload": {canonical}}}\n'


# -- configuration -----------------------------------------------------------------------------------------
def read_config_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a TOML configuration; raises ``ValueError`` naming the file for syntax errors."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: invalid TOML: {exc}") from exc


def _allowed_keys(optimizers: Mapping[str, Any]) -> list[str]:
    return [*TOP_LEVEL_DEFAULTS, *sorted(optimizers), *SECTIONS]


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
    top = _resolve_top_level(table, overrides or {}, source)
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
    from crawlies.kernels.controllers import CONTROLLER_KINDS
    from crawlies.kernels.tasks import Task
    from crawlies.optim import OPTIMIZERS, check_controller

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
    """The optimizer's config and the ``opcodes``/``trees``/``cpg``/``sim``/``run`` sections."""
    from crawlies.kernels.controllers import CpgConfig, OpcodeConfig, TreeConfig
    from crawlies.kernels.options import SimOptions
    from crawlies.optim import OPTIMIZERS
    from crawlies.optim.compare_config import build_dataclass

    for name, (config_class, _) in OPTIMIZERS.items():  # unused optimizer sections are validated too
        _check_optimizer_section(source, name, table.get(name, {}), config_class)
    name = top["optimizer"]
    config_class, _ = OPTIMIZERS[name]
    opt_table = dict(table.get(name, {}))
    for key, path in _shared_paths(config_class).items():
        _set_path(opt_table, path, top[key])
    out = {"optimizer_config": build_dataclass(config_class, opt_table, f"{source}: [{name}]")}
    for name, cls in (("opcodes", OpcodeConfig), ("trees", TreeConfig), ("cpg", CpgConfig), ("run", RunOptions)):
        sub = table.get(name, {})
        _check_section(source, name, sub, cls)
        out[name] = _construct(source, name, lambda d, cls=cls: cls(**d), _tuples(cls, sub))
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


# -- files ------------------------------------------------------------------------------------------------
def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` so that ``path`` holds either the old or the new content, never a mix (temp file in
    the same directory, fsync, ``os.replace``, fsync of the directory)."""
    path = Path(path)
    fd, tmp = temp_file_beside(path)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)
    return path


def _fsync_directory(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return  # not every platform opens directories
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _format_float(v: float) -> str:
    return repr(float(v))  # exact round trip: resumed and uninterrupted logs compare equal as text


class CheckpointError(ValueError):
    """A checkpoint file cannot be used; the message names the file and why."""


class RunDirectory:
    """The files of one run (see the module docstring)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.config_path = self.path / "config.toml"
        self.creature_path = self.path / "creature.toml"
        self.log_path = self.path / "log.csv"
        self.trace_path = self.path / "trace.jsonl"
        self.best_path = self.path / "best.json"
        self.checkpoint_dir = self.path / "checkpoints"
        #: ``log.csv``'s columns; :meth:`write_config` sets them from the configuration.
        self.log_columns: tuple[str, ...] = LOG_COLUMNS
        self._trace_lines: list[bytes] | None = None  # trace.jsonl as read once for resuming, split in lines

    def holds_run(self) -> bool:
        return self.config_path.exists()

    def check_free(self) -> None:
        """Raise ``ValueError`` unless a new run may start here (no file in the way, no run already)."""
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"out: expected a directory, got the file {self.path}")
        if self.holds_run():
            raise ValueError(
                f"out: {self.path} already holds a run (config.toml); pass resume (--resume) to continue it "
                "or choose another directory"
            )

    def create(self) -> None:
        """Make the directory (and ``checkpoints/``); refuses one that already holds a run."""
        self.check_free()
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)

    def write_config(self, config: EvolveConfig) -> Path:
        self.log_columns = config.log_columns()
        return atomic_write_text(self.config_path, config.to_toml())

    # -- log.csv --------------------------------------------------------------------------------------
    def write_log(self, records: Sequence[IterationRecord]) -> Path:
        """Rewrite ``log.csv`` with exactly these rows (used at the start and on resume)."""
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(self.log_columns)
        writer.writerows(_log_row(r, self.log_columns) for r in records)
        return atomic_write_text(self.log_path, buffer.getvalue())

    def append_log(self, record: IterationRecord) -> None:
        buffer = io.StringIO()
        csv.writer(buffer, lineterminator="\n").writerow(_log_row(record, self.log_columns))
        with open(self.log_path, "a", encoding="utf-8", newline="\n") as fh:
            fh.write(buffer.getvalue())
            fh.flush()
            os.fsync(fh.fileno())

    # -- trace.jsonl ----------------------------------------------------------------------------------
    def write_trace(self, lines: Sequence[str]) -> Path:
        """Rewrite ``trace.jsonl`` with exactly these lines (:func:`trace_line` of each record; at the start
        and on resume)."""
        self._trace_lines = None
        return atomic_write_text(self.trace_path, trace_text(lines))

    def append_trace(self, lines: Sequence[str]) -> None:
        """Append lines to ``trace.jsonl``; :meth:`save_checkpoint` makes them durable before a checkpoint
        that counts them (a line no checkpoint counts yet is not needed to resume)."""
        self._trace_lines = None
        with open(self.trace_path, "a", encoding="utf-8", newline="\n") as fh:
            fh.write(trace_text(lines))

    def _sync_trace(self) -> None:
        if self.trace_path.exists():
            with open(self.trace_path, "rb+") as fh:
                os.fsync(fh.fileno())

    def _checkpoint_trace(self, path: Path, run: Mapping[str, Any]) -> list[Any]:
        """The trace a version-2 checkpoint counts: the first ``trace_count`` lines of ``trace.jsonl``, checked
        against its ``trace_sha256``; raises :class:`CheckpointError` when they are missing or differ."""
        count, digest = run.get("trace_count"), run.get("trace_sha256")
        if isinstance(count, bool) or not isinstance(count, int) or count < 0 or not isinstance(digest, str):
            raise CheckpointError(f"checkpoint {path}: expected trace_count (an integer >= 0) and trace_sha256")
        if self._trace_lines is None:
            try:
                self._trace_lines = self.trace_path.read_bytes().split(b"\n")[:-1]  # the complete lines
            except OSError as exc:
                raise CheckpointError(f"checkpoint {path}: its trace {self.trace_path} is unreadable ({exc})") from exc
        lines = self._trace_lines[:count]
        if len(lines) < count:
            raise CheckpointError(
                f"checkpoint {path}: {self.trace_path} holds {len(lines)} of its {count} generations (truncated)"
            )
        if hashlib.sha256(b"".join(line + b"\n" for line in lines)).hexdigest() != digest:
            raise CheckpointError(
                f"checkpoint {path}: {self.trace_path} is corrupt (its first {count} lines do not match the "
                "checkpoint's SHA-256)"
            )
        try:
            return [json.loads(line) for line in lines]
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:  # only if the digest was forged
            raise CheckpointError(f"checkpoint {path}: {self.trace_path} is unreadable ({exc})") from exc

    # -- checkpoints ----------------------------------------------------------------------------------
    def checkpoint_path(self, generation: int) -> Path:
        return self.checkpoint_dir / f"gen_{generation:04d}.json"

    def checkpoints(self) -> list[tuple[int, Path]]:
        """(generation, path) of every checkpoint file, oldest first."""
        if not self.checkpoint_dir.is_dir():
            return []
        found = []
        for p in self.checkpoint_dir.iterdir():
            m = _CHECKPOINT_NAME.match(p.name)
            if m:
                found.append((int(m.group(1)), p))
        return sorted(found)

    def save_checkpoint(self, generation: int, payload: Mapping[str, Any], *, keep: int) -> Path:
        """Write ``checkpoints/gen_XXXX.json`` atomically (``trace.jsonl`` made durable first, so the lines the
        checkpoint counts are on disk before it is), then delete all but the newest ``keep``.

        ``payload["run"]`` holds ``trace_count`` and ``trace_sha256`` instead of the trace (see the module
        docstring): by generation 200 of 256 genomes the trace was 40 % of a checkpoint, and it kept growing."""
        text = checkpoint_text({**payload, "generation": generation})
        self._sync_trace()
        path = atomic_write_text(self.checkpoint_path(generation), text)
        for _, old in self.checkpoints()[:-keep]:
            old.unlink(missing_ok=True)
        return path

    def read_checkpoint(self, path: Path) -> dict[str, Any]:
        """The payload of one checkpoint, its ``run`` with the ``trace`` (a version-2 checkpoint's read from
        ``trace.jsonl``); raises :class:`CheckpointError` naming the file and the problem."""
        try:
            body = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CheckpointError(f"checkpoint {path} is unreadable ({exc})") from exc
        if not isinstance(body, dict) or body.get("kind") != "crawlies-checkpoint":
            raise CheckpointError(f"checkpoint {path} is not a crawlies checkpoint")
        version = body.get("format_version")
        if isinstance(version, bool) or version not in READABLE_CHECKPOINT_VERSIONS:
            raise CheckpointError(
                f"checkpoint {path}: format_version: expected one of {READABLE_CHECKPOINT_VERSIONS}, got {version!r}"
            )
        payload = body.get("payload")
        if not isinstance(payload, dict) or hashlib.sha256(canonical_json(payload).encode()).hexdigest() != body.get(
            "sha256"
        ):
            raise CheckpointError(f"checkpoint {path} is corrupt (its SHA-256 does not match its content)")
        m = _CHECKPOINT_NAME.match(path.name)
        if m and payload.get("generation") != int(m.group(1)):
            raise CheckpointError(
                f"checkpoint {path}: generation: expected {int(m.group(1))}, got {payload.get('generation')!r}"
            )
        run = payload.get("run")
        if version >= 2 and isinstance(run, dict):  # the trace it counts, in place of the count
            trace = self._checkpoint_trace(path, run)
            rest = {k: v for k, v in run.items() if k not in ("trace_count", "trace_sha256")}
            payload = {**payload, "run": {**rest, "trace": trace}}
        return payload

    # -- best.json ------------------------------------------------------------------------------------
    def write_best(self, best: Mapping[str, Any]) -> Path:
        return atomic_write_text(self.best_path, json.dumps(best, indent=2) + "\n")


_Write = tuple[Callable[..., Any], tuple[Any, ...], dict[str, Any]]
#: Whether a run's :class:`WriteBehind` defers its writes into the next generation's kernel (``False``: each
#: write is done when submitted). ``None``: only when the rollouts run on a GPU, where a launch returns at once
#: and the host then waits for the kernel; on the CPU the launch itself runs the rollouts, so there is no wait
#: to fill.
WRITE_BEHIND: bool | None = None


class WriteBehind:
    """A run directory's writes, deferred from the end of one generation into the next one's kernel.

    :meth:`submit` queues a write (a callable and its arguments, which must not be changed afterwards). The
    evaluator calls :meth:`drain` between launching a batch's rollouts and waiting for them (its ``on_wait``
    hook), so on a GPU encoding a checkpoint's JSON and the fsyncs take no time from the run. Writes run in
    the run's own thread and in submission order: there is no thread to contend with the run for the GIL
    (a writer thread did, and made generations slower even where the host only waits for the GPU). The run
    calls :meth:`flush` before it queues a generation's writes, so whatever the hook has not drained is
    written then and the files lag the run by at most one generation (a process killed outright loses at
    most that generation's writes more than without deferral). A failed write is kept and raised, once, by
    the next :meth:`submit`, :meth:`flush` or :meth:`close` (never inside the evaluator), and every write
    after it is dropped, so the directory keeps what was on disk before the failure and its newest complete
    checkpoint is the one to resume from. Use it as a context manager: the queued writes are done when the
    run returns or raises.
    """

    def __init__(self, *, deferred: bool = True) -> None:
        self.deferred = bool(deferred)
        self._queue: list[_Write] = []
        self._error: BaseException | None = None
        self._raised = False

    def submit(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        """Queue ``fn(*args, **kwargs)`` (run it now when not deferred); raises an earlier write's error."""
        self._raise_pending()
        if self._error is not None:
            return  # raised once already: the run is stopping, later writes are dropped
        self._queue.append((fn, args, kwargs))
        if not self.deferred:
            self.drain()
            self._raise_pending()

    def drain(self) -> None:
        """Do the queued writes in order; a failure is kept for :meth:`submit`/:meth:`flush`, not raised."""
        queued, self._queue = self._queue, []
        for fn, args, kwargs in queued:
            if self._error is not None:
                return
            try:
                fn(*args, **kwargs)
            except Exception as exc:  # raised in the run's loop, not in the evaluator that drains
                self._error = exc

    def _raise_pending(self) -> None:
        if self._error is not None and not self._raised:
            self._raised = True
            raise self._error

    def flush(self) -> None:
        """Do every queued write now; raises the first failed write's error."""
        self.drain()
        self._raise_pending()

    close = flush

    def __enter__(self) -> WriteBehind:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        try:  # the run already failed: finish the writes, but report the first error (the run's)
            self.close()
        except Exception:
            log.debug("a queued run-directory write failed after the run's own error", exc_info=True)


def _log_row(r: IterationRecord, columns: Sequence[str] = LOG_COLUMNS) -> list[str]:
    extra = [_format_float(r.extra.get(c, math.nan)) for c in columns[len(LOG_COLUMNS) :]]
    return [
        str(r.iteration),
        _format_float(r.best),
        _format_float(r.median),
        _format_float(r.mean),
        _format_float(r.std),
        str(r.rollouts),
        _format_float(r.wall_seconds),
        _format_float(r.best_metrics.get("body_lengths", math.nan)),
        *extra,
    ]


def read_log(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """Rows of a ``log.csv`` as dicts of strings (column -> text)."""
    with open(path, encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))
