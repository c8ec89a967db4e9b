"""Run directories of ``crawlies evolve``.

A run directory holds::

    config.toml              the fully resolved configuration (loadable with --config)
    creature.toml            the creature, when it is not a built-in
    log.csv                  one row per generation
    trace.jsonl              the run's trace: one line per generation, the canonical JSON of its record
    best.json                the best genome so far, with everything needed to replay it
    checkpoints/gen_XXXX.json  the newest few checkpoints, written atomically
    checkpoints/trace.jsonl  a copy of trace.jsonl, for the checkpoints to fall back on

Checkpoint files are ``{"format_version", "kind": "crawlies-checkpoint", "sha256", "payload"}``; the
SHA-256 is over the canonical JSON of ``payload`` (sorted keys, no spaces), so a truncated or altered
file is detected. Since format version 2 a checkpoint does not repeat the trace: its ``run`` holds
``trace_count`` (generations so far) and ``trace_sha256`` (the SHA-256 of ``trace.jsonl``'s first
``trace_count`` lines), so its size stays the same however long the run (a version-1 checkpoint held the
whole trace and still reads). Every checkpoint counts the early lines, so one damaged line there would leave
no checkpoint usable: the checkpoints' own copy of the trace, written alongside, is then used instead, checked
against the same SHA-256, and ``trace.jsonl`` is written again from it. Everything here is read as
:mod:`crawlies.creatures.textfile` says (regular files, byte limits, bounded nesting): a damaged or hostile
file is a one-line error, and a checkpoint that cannot be read falls back to the one before it.

The experiment configuration is :mod:`crawlies.run_config`'s; its public names are re-exported here. This
module imports only the standard library at import time (``import crawlies`` stays fast); the kernels and
optimizers load when a configuration is resolved.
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
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crawlies.creatures.atomic import atomic_write_text
from crawlies.creatures.limits import LIMITS
from crawlies.creatures.textfile import (
    DataFileError,
    decode_text,
    load_json_file,
    parse_json,
    read_data_bytes,
    read_data_text,
)
from crawlies.run_config import (
    LOG_COLUMNS,
    RESUMABLE_CHANGES,
    SECTIONS,
    TOP_LEVEL_DEFAULTS,
    EvolveConfig,
    RunOptions,
    build_config,
    canonical_json,
    read_config_file,
    resume_config,
)

if TYPE_CHECKING:
    from crawlies.optim.base import IterationRecord

__all__ = [
    "BEST_FORMAT_VERSION",
    "CHECKPOINT_FORMAT_VERSION",
    "LOG_COLUMNS",
    "READABLE_CHECKPOINT_VERSIONS",
    "RESUMABLE_CHANGES",
    "SECTIONS",
    "TOP_LEVEL_DEFAULTS",
    "WRITE_BEHIND",
    "CheckpointError",
    "EvolveConfig",
    "RunDirectory",
    "RunOptions",
    "WriteBehind",
    "atomic_write_text",
    "build_config",
    "canonical_json",
    "checkpoint_text",
    "read_best_file",
    "read_config_file",
    "read_log",
    "resume_config",
    "trace_line",
    "trace_text",
]

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT_VERSION = 2
#: Checkpoint format versions :meth:`RunDirectory.read_checkpoint` reads (1: the trace inside the checkpoint).
READABLE_CHECKPOINT_VERSIONS = (1, 2)
BEST_FORMAT_VERSION = 1
_CHECKPOINT_NAME = re.compile(r"^gen_(\d{4,})\.json$")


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


# -- files ------------------------------------------------------------------------------------------------
def _format_float(v: float) -> str:
    return repr(float(v))  # exact round trip: resumed and uninterrupted logs compare equal as text


class CheckpointError(ValueError):
    """A checkpoint file cannot be used; the message names the file and why."""


#: What :func:`~crawlies.creatures.format.temp_file_beside` names a temporary file: ``.<name>.<12 hex>.tmp``.
_TEMP_NAME = re.compile(r"^\..+\.[0-9a-f]{12}\.tmp$")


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
        #: The copy of ``trace.jsonl`` that checkpoints fall back on when ``trace.jsonl`` is damaged.
        self.trace_copy_path = self.checkpoint_dir / "trace.jsonl"
        #: ``log.csv``'s columns; :meth:`write_config` sets them from the configuration.
        self.log_columns: tuple[str, ...] = LOG_COLUMNS
        # trace.jsonl and its copy as read once for resuming: their complete lines, or why they are unreadable
        self._trace_lines: dict[Path, list[bytes] | str] = {}
        self._trace_copy_used = False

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
        """Write ``config.toml``: the first write of a run started or resumed here, so it first removes the
        temporary files that killed writes left (:meth:`remove_stale_temp_files`)."""
        self.remove_stale_temp_files()
        self.log_columns = config.log_columns()
        return atomic_write_text(self.config_path, config.to_toml())

    def remove_stale_temp_files(self) -> list[Path]:
        """Delete the temporary files of atomic writes (``.<name>.<12 hex>.tmp``, this package's naming only) in
        the directory and ``checkpoints/``: a run writes nowhere else, and one that opens the directory has
        no write in flight, so any there is what a killed write left. Returns those deleted."""
        removed = []
        for directory in (self.path, self.checkpoint_dir):
            try:
                entries = list(os.scandir(directory))
            except OSError:  # not there (yet)
                continue
            for entry in entries:
                if _TEMP_NAME.match(entry.name) and entry.is_file(follow_symlinks=False):
                    Path(entry.path).unlink(missing_ok=True)
                    removed.append(Path(entry.path))
        if removed:
            log.info("%s: removed %d temporary file(s) of interrupted writes", self.path, len(removed))
        return removed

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
        """Rewrite ``trace.jsonl`` and its copy in ``checkpoints/`` with exactly these lines (:func:`trace_line`
        of each record; at the start and on resume, which so repairs a damaged one)."""
        self._trace_lines = {}
        self.checkpoint_dir.mkdir(exist_ok=True)  # it may have been deleted: the run then starts over
        atomic_write_text(self.trace_copy_path, trace_text(lines))
        return atomic_write_text(self.trace_path, trace_text(lines))

    def append_trace(self, lines: Sequence[str]) -> None:
        """Append lines to ``trace.jsonl`` and its copy; :meth:`save_checkpoint` makes them durable before a
        checkpoint that counts them (a line no checkpoint counts yet is not needed to resume)."""
        self._trace_lines = {}
        text = trace_text(lines)
        for path in (self.trace_path, self.trace_copy_path):
            with open(path, "a", encoding="utf-8", newline="\n") as fh:
                fh.write(text)

    def _sync_trace(self) -> None:
        """fsync ``trace.jsonl`` (not its copy: the copy guards against a damaged file, not a lost disk cache,
        and a second fsync would cost each checkpoint about 4 ms more on a plain disk)."""
        if self.trace_path.exists():
            with open(self.trace_path, "rb+") as fh:
                os.fsync(fh.fileno())

    def _read_trace(self, path: Path) -> list[bytes] | str:
        """The complete lines of ``path`` (read once), or why it cannot be read."""
        if path not in self._trace_lines:
            try:
                data = read_data_bytes(path, limit=LIMITS.trace_bytes, limit_name="limits.trace_bytes")
                self._trace_lines[path] = data.split(b"\n")[:-1]
            except (OSError, DataFileError) as exc:
                self._trace_lines[path] = f"{path} is unreadable ({exc})"
        return self._trace_lines[path]

    def _matching_trace(self, path: Path, count: int, digest: str) -> list[bytes] | str:
        """The first ``count`` lines of ``path`` if their SHA-256 is ``digest``, else why not."""
        lines = self._read_trace(path)
        if isinstance(lines, str):
            return lines
        if len(lines) < count:
            return f"{path} holds {len(lines)} of its {count} generations (truncated)"
        lines = lines[:count]
        if hashlib.sha256(b"".join(line + b"\n" for line in lines)).hexdigest() != digest:
            return f"{path} is corrupt (its first {count} lines do not match the checkpoint's SHA-256)"
        return lines

    def _checkpoint_trace(self, path: Path, run: Mapping[str, Any]) -> list[Any]:
        """The trace a version-2 checkpoint counts: the first ``trace_count`` lines of ``trace.jsonl``, checked
        against its ``trace_sha256``, or where those do not match, of the copy in ``checkpoints/`` (every
        checkpoint counts the early lines, so one damaged line there would otherwise leave none usable);
        raises :class:`CheckpointError` when neither matches."""
        count, digest = run.get("trace_count"), run.get("trace_sha256")
        if isinstance(count, bool) or not isinstance(count, int) or count < 0 or not isinstance(digest, str):
            raise CheckpointError(f"checkpoint {path}: expected trace_count (an integer >= 0) and trace_sha256")
        copy = [self.trace_copy_path] if self.trace_copy_path.exists() else []  # none from before the copy
        reasons: list[str] = []
        for source in [self.trace_path, *copy]:
            lines = self._matching_trace(source, count, digest)
            if isinstance(lines, str):
                reasons.append(lines)
                continue
            if reasons and not self._trace_copy_used:
                self._trace_copy_used = True
                log.warning("%s; its copy %s matches checkpoint %s, so the run resumes with it (and trace.jsonl "
                            "is written again from it)", reasons[0], source, path.name)
            try:
                return [parse_json(decode_text(line, source=f"{source}: line {k + 1}"),
                                   source=f"{source}: line {k + 1}") for k, line in enumerate(lines)]
            except DataFileError as exc:  # only if the digest was forged
                raise CheckpointError(f"checkpoint {path}: {exc}") from None
        raise CheckpointError(f"checkpoint {path}: {'; '.join(reasons)}")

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
        self.checkpoint_dir.mkdir(exist_ok=True)
        path = atomic_write_text(self.checkpoint_path(generation), text)
        for _, old in self.checkpoints()[:-keep]:
            old.unlink(missing_ok=True)
        return path

    def read_checkpoint(self, path: Path) -> dict[str, Any]:
        """The payload of one checkpoint, its ``run`` with the ``trace`` (a version-2 checkpoint's read from
        ``trace.jsonl``); raises :class:`CheckpointError` naming the file and the problem (a file that is not
        a regular one, too large, not UTF-8 or nested too deeply is unreadable, as a truncated one is)."""
        try:
            body = load_json_file(path, depth=LIMITS.genome_nesting_depth)
        except (OSError, DataFileError) as exc:
            raise CheckpointError(f"checkpoint {path} is unreadable ({str(exc).removeprefix(f'{path}: ')})") from exc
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
        """Write ``best.json``, its ``score`` in sorted key order: the best metrics of a resumed run come from
        its checkpoint, whose canonical JSON sorts them, so only a fixed order makes a resumed run's file the
        same bytes as the uninterrupted run's."""
        doc = dict(best)
        if isinstance(doc.get("score"), Mapping):
            doc["score"] = dict(sorted(doc["score"].items()))
        return atomic_write_text(self.best_path, json.dumps(doc, indent=2) + "\n")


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


def read_best_file(path: str | os.PathLike[str]) -> Any:
    """Parse a ``best.json`` as :mod:`~crawlies.creatures.textfile` reads data (a regular file, within
    ``LIMITS.file_bytes``, UTF-8, nested at most ``LIMITS.genome_nesting_depth`` levels); raises ``ValueError``
    naming the file (``FileNotFoundError`` when there is none)."""
    return load_json_file(path, depth=LIMITS.genome_nesting_depth)


def read_log(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """Rows of a ``log.csv`` as dicts of strings (column -> text)."""
    return list(csv.DictReader(io.StringIO(read_data_text(path, limit=LIMITS.trace_bytes,
                                                          limit_name="limits.trace_bytes"), newline="")))
