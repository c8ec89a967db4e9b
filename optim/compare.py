"""The comparison harness: optimizers × creatures × tasks × seeds at equal rollout budgets.

:func:`compare` plans one run per (optimizer, creature, task, seed), runs what is not finished yet, and
writes into ``out``::

    results.csv        one row per run and budget checkpoint (optimizer, creature, task, seed, rollouts,
                       wall_seconds, best_fitness, status)
    summary.md         per optimizer × creature × task: median and IQR of the best fitness at the budget,
                       rollouts to reach a target, wall time, failures; and who won
    convergence.png    best fitness vs rollouts and vs wall time, median and IQR band over seeds
    best_grid.mp4      every optimizer's best run side by side (rows: creature × task)
    compare.toml       the resolved configuration (``crawlies compare --config`` takes it back)
    calls.json         every call that worked on this directory: when, runs done, wall time, load average,
                       package versions
    runs/<creature>/<task>/<optimizer>/seed_<k>.json   one result per run, written atomically, with the package
                       versions it was made with (:mod:`crawlies.optim.versions`)

Resumable: a run whose result file exists (same settings) is not run again; a run that raises is
recorded as failed (``status`` column) and the others go on; a run in progress checkpoints itself every
``checkpoint_seconds`` and resumes from there (ending as it would have; a checkpoint written under other package
versions is not resumed). One table holds runs made with one set of package versions: a directory whose
finished runs were made with other versions than the runs still to do (or each other) is refused unless
``mixed_versions`` is given (:class:`MixedVersionsError`). Budgets count rollouts (a
backward pass counts as one); every run stops before the batch that would exceed its budget.

Genomes: by default the GA and the hybrid evolve op-code programs (the seed's representation, whose
discrete structure is what a GA is for), every continuous optimizer the CPG controller's unit-box
vector — with gradients from the differentiable rollout when the problem can give them
(:class:`~crawlies.optim.parameter_problem.CpgParameterProblem`). ``controllers`` overrides this per
optimizer.

Configuration (:mod:`crawlies.optim.compare_config`) comes from a TOML file and/or keyword arguments,
which win.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from crawlies.creatures.limits import LIMITS
from crawlies.creatures.textfile import load_json_file
from crawlies.optim.compare_config import (
    LIST_KEYS,
    CompareConfig,
    build_dataclass,
    config_from_table,
    load_compare_config,
    optimizer_config,
    optimizer_table,
    plain,
    top_level_keys,
)
from crawlies.optim.versions import (
    describe_versions,
    drift_from_here,
    package_versions,
    recorded_versions,
    version_differences,
    version_fields,
)

log = logging.getLogger(__name__)

RUN_FORMAT_VERSION = 1
RUN_KIND = "crawlies-compare-run"
STATUSES = ("ok", "failed")
__all__ = [
    "CompareConfig",
    "CompareEvent",
    "CompareResult",
    "Executor",
    "MixedVersionsError",
    "RunSpec",
    "check_versions",
    "compare",
    "config_from_table",
    "execute_run",
    "load_compare_config",
    "optimizer_config",
    "plan_runs",
    "process_executor",
    "read_result",
    "robustness",
    "serial_executor",
]


# -- runs ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunSpec:
    """One run of the matrix: plain, picklable data (what a worker process or a cluster task receives).

    Attributes:
        optimizer, creature, task, seed: Which run.
        controller: The genome the optimizer evolves.
        budget: Rollouts.
        seconds: Evaluation duration [s].
        device: Warp device (``None``: automatic).
        section: The optimizer's merged config table.
        result_path: Where the run's result file goes.
        threads: CPU shards of the evaluator (``None``: one per core).
        checkpoint_seconds: Checkpoint interval [s] (0: never).
        robustness_copies, robustness_sigma: The best genome's nudged re-scoring (:func:`robustness`; 0 copies:
            none). Like the thread count, not part of :meth:`key`: it does not change the run.
    """

    optimizer: str
    creature: str
    task: str
    seed: int
    controller: str
    budget: int
    seconds: float
    device: str | None
    section: Mapping[str, Any]
    result_path: str
    threads: int | None = None
    checkpoint_seconds: float = 60.0
    robustness_copies: int = 0
    robustness_sigma: float = 1e-6

    @property
    def label(self) -> str:
        return f"{self.optimizer} / {self.creature} / {self.task} / seed {self.seed}"

    @property
    def checkpoint_path(self) -> Path:
        p = Path(self.result_path)
        return p.with_name(p.stem + ".checkpoint.json")

    def key(self) -> str:
        """SHA-256 of everything that shapes the run's result (not where files go, nor thread counts)."""
        keep = ("optimizer", "creature", "task", "seed", "controller", "budget", "seconds", "device", "section")
        d = {k: plain(getattr(self, k)) for k in keep}
        return hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def plan_runs(config: CompareConfig, out: str | os.PathLike[str]) -> list[RunSpec]:
    """Every run of the matrix, in the order creature, task, optimizer, seed."""
    out = Path(out)
    threads = 1 if config.workers > 1 else None
    specs = []
    for creature in config.creatures:
        for task in config.tasks:
            for optimizer in config.optimizers:
                section = optimizer_table(config, optimizer)
                for seed in config.seeds:
                    path = out / "runs" / _slug(creature) / _slug(task) / _slug(optimizer) / f"seed_{seed}.json"
                    specs.append(RunSpec(optimizer, creature, task, int(seed), config.controller_of(optimizer),
                                         config.budget, float(config.seconds), config.device, section, str(path),
                                         threads, float(config.checkpoint_seconds), config.robustness_copies,
                                         float(config.robustness_sigma)))
    return specs


def _slug(name: str) -> str:
    stem = Path(name).stem if name.endswith((".toml", ".json")) else name
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in stem)


def read_result(spec: RunSpec) -> dict[str, Any] | None:
    """The run's finished result, or ``None`` when it has none (or one written with other settings)."""
    path = Path(spec.result_path)
    if not path.is_file():
        return None
    try:
        doc = load_json_file(path, depth=LIMITS.genome_nesting_depth)
    except (OSError, ValueError) as exc:
        log.warning("%s: unreadable (%s); the run is done again", path, exc)
        return None
    if not isinstance(doc, dict) or doc.get("kind") != RUN_KIND or doc.get("format_version") != RUN_FORMAT_VERSION:
        log.warning("%s: not a crawlies compare run result; the run is done again", path)
        return None
    if doc.get("key") != spec.key():
        log.info("%s: written with other settings; the run is done again", path)
        return None
    return doc


def execute_run(spec: RunSpec) -> dict[str, Any]:
    """Do one run (resuming from its checkpoint when there is one), write its result file, return it.

    Exceptions from the run become a result with status ``"failed"``; ``KeyboardInterrupt`` propagates
    (the checkpoint stays for the next attempt).
    """
    trace: list[list] = []
    start = time.perf_counter()
    try:
        result, problem, extra = _run(spec, trace)
    except Exception as exc:
        log.warning("%s failed: %s", spec.label, exc)
        doc = _document(spec, "failed", f"{type(exc).__name__}: {exc}", trace,
                        wall_seconds=trace[-1][1] if trace else time.perf_counter() - start)
        doc["error"] = traceback.format_exc(limit=8)
    else:
        best = None if result.best_genome is None else problem.genome_to_json(result.best_genome)
        status, message = "ok", result.message
        if result.rollouts == 0:  # a budget below the first batch evaluates nothing: say so, not an empty "ok"
            status = "failed"
            message = (f"the budget of {spec.budget} rollouts is smaller than the optimizer's first batch "
                       f"({result.message}): raise the budget or lower the optimizer's population")
            log.warning("%s failed: %s", spec.label, message)
        doc = _document(spec, status, message, trace, wall_seconds=result.wall_seconds)
        doc.update(stop=result.status.value, best_fitness=_finite_or_none(result.best_fitness), best_genome=best,
                   best_metrics={k: _finite_or_none(v) for k, v in result.best_metrics.items()},
                   rollouts=result.rollouts, **extra)
        if _needs_robustness(doc, spec.robustness_copies, spec.robustness_sigma):
            try:
                doc["robustness"] = robustness(spec, doc, spec.robustness_copies, spec.robustness_sigma, problem)
            except Exception as exc:  # the run itself is done: keep it; compare() tries the re-scoring again
                log.warning("%s: nudged re-scoring of the best failed: %s", spec.label, exc)
    _write_result(spec, doc)
    spec.checkpoint_path.unlink(missing_ok=True)
    return doc


def _write_result(spec: RunSpec, doc: Mapping[str, Any]) -> None:
    """Write (or rewrite) a run's result file atomically."""
    from crawlies.creatures.atomic import atomic_write_text

    path = Path(spec.result_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(doc) + "\n")


def robustness(spec: RunSpec, doc: Mapping[str, Any], copies: int, sigma: float, problem=None) -> dict[str, Any]:
    """The ``robustness`` entry of a finished run's result: its best genome re-scored ``copies`` times with
    every continuous parameter nudged by relative noise ``sigma``
    (:func:`~crawlies.optim.genomes.perturbed_copies`, one batch: the numbers ``crawlies replay
    --perturb`` gives for the same genome, creature, task and device).

    Returns ``{"copies", "sigma", "fitness": [...], "median"}``; non-finite fitness is written as ``None``.
    ``problem``: the run's own (:func:`make_problem` otherwise).
    """
    from crawlies.optim.genomes import perturbed_copies

    problem = problem if problem is not None else make_problem(spec)
    program = problem.decode(problem.genome_from_json(doc["best_genome"]))
    fitness = problem.evaluator.evaluate(perturbed_copies(program, copies, sigma)).fitness
    return {"copies": copies, "sigma": sigma, "fitness": [_finite_or_none(v) for v in fitness],
            "median": _finite_or_none(float(np.median(fitness)))}


def _needs_robustness(doc: Mapping[str, Any], copies: int, sigma: float) -> bool:
    if copies < 1 or doc.get("status") != "ok" or doc.get("best_genome") is None:
        return False
    done = doc.get("robustness")
    return not (isinstance(done, Mapping) and done.get("copies") == copies and done.get("sigma") == sigma)


def _document(spec: RunSpec, status: str, message: str, trace: list, *, wall_seconds: float) -> dict[str, Any]:
    return {
        "kind": RUN_KIND,
        "format_version": RUN_FORMAT_VERSION,
        "key": spec.key(),
        "spec": {k: plain(v) for k, v in asdict(spec).items() if k not in ("result_path", "threads")},
        "status": status,
        "message": message,
        "trace": trace,
        "wall_seconds": wall_seconds,
        **version_fields(),  # of the process that did the run (a Ray task's may differ from the caller's)
    }


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def make_problem(spec: RunSpec):
    """The problem of one run: the creature, task and controller on its own evaluator."""
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.loop_fitness import make_evaluator
    from crawlies.kernels.tasks import Task
    from crawlies.optim.problem import VECTOR_CONTROLLERS, ControllerProblem

    creature = load_creature(spec.creature)
    evaluator = make_evaluator(creature, Task.parse(spec.task), seconds=spec.seconds, device=spec.device,
                               threads=spec.threads)
    if spec.controller in VECTOR_CONTROLLERS:
        try:
            from crawlies.optim.parameter_problem import CpgParameterProblem
        except ImportError:
            pass
        else:
            return CpgParameterProblem(evaluator, controller=spec.controller)
    return ControllerProblem(evaluator, spec.controller)


def _run(spec: RunSpec, trace: list[list]):
    from crawlies.optim import OPTIMIZERS, make_optimizer, run

    config_class, _ = OPTIMIZERS[spec.optimizer]
    optimizer = make_optimizer(spec.optimizer, build_dataclass(config_class, spec.section, f"[{spec.optimizer}]"))
    problem = make_problem(spec)
    resume = _read_checkpoint(spec)
    if resume is not None:
        trace.extend([r.rollouts, r.wall_seconds, _finite_or_none(r.best)] for r in resume.trace)
    saver = _CheckpointSaver(spec)

    def record(progress) -> None:
        r = progress.record
        trace.append([r.rollouts, r.wall_seconds, _finite_or_none(r.best)])
        saver(progress)

    try:
        result = run(problem, optimizer, budget_rollouts=spec.budget, seed=spec.seed, callbacks=[record],
                     resume=resume)
    finally:
        close = getattr(optimizer, "close", None)
        if callable(close):
            close()
    return result, problem, {"resumed": resume is not None}


def _read_checkpoint(spec: RunSpec):
    from crawlies.optim import RunCheckpoint

    path = spec.checkpoint_path
    if not path.is_file():
        return None
    try:
        doc = load_json_file(path, depth=LIMITS.genome_nesting_depth)
        if doc.get("key") != spec.key():
            raise ValueError("written with other settings")
        if drift := drift_from_here(doc):
            raise ValueError("written with " + ", ".join(drift))
        checkpoint = RunCheckpoint.from_dict(doc["run"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        log.warning("%s: unusable checkpoint (%s); starting the run afresh", path, exc)
        return None
    log.info("%s: resuming after %d rollouts", spec.label, checkpoint.rollouts)
    return checkpoint


class _CheckpointSaver:
    """Run-loop callback: every ``checkpoint_seconds`` of wall time, write the run's checkpoint atomically."""

    def __init__(self, spec: RunSpec) -> None:
        self.spec, self.last = spec, time.perf_counter()

    def __call__(self, progress) -> None:
        every = self.spec.checkpoint_seconds
        if every <= 0 or time.perf_counter() - self.last < every:
            return
        from crawlies.creatures.atomic import atomic_write_text

        doc = {"key": self.spec.key(), **version_fields(), "run": progress.checkpoint().to_dict()}
        path = self.spec.checkpoint_path
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(doc) + "\n")
        self.last = time.perf_counter()


# -- executing the matrix -------------------------------------------------------------------------------------
#: Applies a function to every run spec and yields the results as they finish (any order).
Executor = Callable[[Callable[[RunSpec], dict], Sequence[RunSpec]], Iterable[dict]]


def serial_executor(fn: Callable[[RunSpec], dict], specs: Sequence[RunSpec]) -> Iterable[dict]:
    """One run after the other, in this process."""
    for spec in specs:
        yield fn(spec)


def process_executor(workers: int) -> Executor:
    """``workers`` runs at once, each in its own process (spawned: Warp and NLopt threads don't fork well).

    An interrupt (or any error) terminates the worker processes at once; runs in progress keep their
    checkpoints. The calling script needs the ``if __name__ == "__main__":`` guard of spawned processes.
    """
    import multiprocessing

    def execute(fn: Callable[[RunSpec], dict], specs: Sequence[RunSpec]) -> Iterable[dict]:
        pool = multiprocessing.get_context("spawn").Pool(workers)
        try:
            yield from pool.imap_unordered(fn, specs, chunksize=1)
        except BaseException:
            pool.terminate()
            raise
        else:
            pool.close()
        finally:
            pool.join()

    return execute


@dataclass(frozen=True)
class CompareEvent:
    """What a progress callback sees: ``kind`` is ``"skip"`` (finished earlier) or ``"done"``;
    ``index`` counts runs handled so far (1-based) out of ``total``."""

    kind: str
    spec: RunSpec
    result: Mapping[str, Any]
    index: int
    total: int


@dataclass(frozen=True)
class CompareResult:
    """What :func:`compare` returns.

    Attributes:
        config: The resolved configuration.
        out: The output directory.
        runs: Every run's result document, in plan order.
        summary: One row per optimizer × creature × task (see :func:`crawlies.optim.compare_summary.summarize`).
        files: Name -> path of the files written (``results``, ``summary``, ``convergence``, ``video``).
        ran, skipped: Runs done now, and runs found finished.
        wall_seconds: Wall time of this call [s].
    """

    config: CompareConfig
    out: Path
    runs: tuple[Mapping[str, Any], ...]
    summary: tuple[Any, ...]
    files: Mapping[str, Path]
    ran: int
    skipped: int
    wall_seconds: float


def compare(
    config: CompareConfig | str | os.PathLike[str] | None = None,
    *,
    out: str | os.PathLike[str],
    retry_failed: bool = False,
    command: str | None = None,
    notes: Sequence[str] = (),
    progress: Callable[[CompareEvent], None] | None = None,
    executor: Executor | None = None,
    render_video: Callable[[Any, Path], Path | None] | None = None,
    mixed_versions: bool = False,
    **overrides: Any,
) -> CompareResult:
    """Run the comparison (what is not finished yet) and write its outputs into ``out``.

    Args:
        config: A :class:`CompareConfig`, a TOML file, or ``None`` (defaults).
        out: Output directory (created; reused to resume).
        retry_failed: Run again the runs recorded as failed.
        command: The command line that produced this, quoted in ``summary.md``.
        notes: Lines for the notes section of ``summary.md`` (e.g. what was left out and why).
        progress: Called after every run (done or skipped).
        executor: How runs are executed (default: in this process, or ``config.workers`` processes).
        render_video: Renders best_grid.mp4 from a :class:`~crawlies.optim.compare_report.VideoGrid` (``None``:
            no video; ``crawlies.compare`` passes :func:`crawlies.comparison.render_best_grid`).
        mixed_versions: Put runs made with different package versions into one table (``summary.md`` then
            lists each set of versions and its runs); without it such a directory is refused.
        **overrides: :class:`CompareConfig` fields that replace the file's or object's values
            (``None`` values are ignored).

    Raises:
        ValueError: bad configuration (naming the file, the key, the expected and actual value).
        MixedVersionsError: the table would hold runs made with different package versions (checked before any
            run, against this process's versions, and again after, when workers elsewhere did runs).
    """
    from crawlies.optim import compare_report as report
    from crawlies.optim import compare_summary

    started, started_at, load_at_start = time.perf_counter(), time.strftime("%Y-%m-%d %H:%M %Z"), _load_average()
    config = _resolve(config, overrides)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    specs = plan_runs(config, out)
    docs: dict[str, Mapping[str, Any]] = {}
    todo = []
    for spec in specs:
        doc = read_result(spec)
        if doc is not None and (doc["status"] == "ok" or not retry_failed):
            docs[spec.result_path] = doc
        else:
            todo.append(spec)
    if not mixed_versions:
        rescore = any(_needs_robustness(d, config.robustness_copies, config.robustness_sigma) for d in docs.values())
        check_versions(specs, docs, here=package_versions() if todo or rescore else None, out=out)
    handled = 0
    for spec in specs:
        if spec.result_path in docs:
            handled += 1
            if progress is not None:
                progress(CompareEvent("skip", spec, docs[spec.result_path], handled, len(specs)))
    run_all = executor or (process_executor(config.workers) if config.workers > 1 and len(todo) > 1
                           else serial_executor)
    by_path = {s.result_path: s for s in todo}
    for doc in run_all(execute_run, todo):
        spec = by_path[_result_path_of(doc, todo)]
        docs[spec.result_path] = doc
        handled += 1
        if progress is not None:
            progress(CompareEvent("done", spec, doc, handled, len(specs)))
    for spec in specs:  # runs finished earlier, or with other robustness settings, get theirs now
        finished = docs[spec.result_path]
        if _needs_robustness(finished, config.robustness_copies, config.robustness_sigma):
            try:
                entry = robustness(spec, finished, config.robustness_copies, config.robustness_sigma)
            except Exception as exc:  # the run stays as it is; its summary cell says "—"
                log.warning("%s: nudged re-scoring of the best failed: %s", spec.label, exc)
                continue
            docs[spec.result_path] = {**finished, "robustness": entry}
            _write_result(spec, docs[spec.result_path])
    if not mixed_versions and todo:  # the runs done now record their workers' versions
        check_versions(specs, docs, out=out)
    runs = tuple(docs[s.result_path] for s in specs)
    call = {"started": started_at, "ran": len(todo), "skipped": len(specs) - len(todo),
            "load_average": load_at_start, "versions": package_versions()}
    files = report.write_reports(config, specs, runs, out, command=command, started=started, notes=notes, call=call,
                                 render_video=render_video)
    summary = compare_summary.summarize(config, specs, runs)
    return CompareResult(config, out, runs, tuple(summary), files, len(todo), len(specs) - len(todo),
                         time.perf_counter() - started)


class MixedVersionsError(ValueError):
    """A comparison table would hold runs made with different package versions (:func:`check_versions`)."""


def check_versions(specs: Sequence[RunSpec], docs: Mapping[str, Mapping[str, Any]], *,
                   here: Mapping[str, str | None] | None = None, out: str | os.PathLike[str] = ".") -> None:
    """Raise :class:`MixedVersionsError` unless every finished run in ``docs`` (result path -> document) and,
    when given, ``here`` (the versions the runs still to do will be made with) record the same package versions.

    A run file that records no versions (written before crawlies recorded them) is of unknown versions: it
    agrees only with others that record none. The message names the first two runs that differ, the package
    and both versions.
    """
    seen: list[tuple[str, dict[str, str | None]]] = [
        (_relative(spec.result_path, out), recorded_versions(docs[spec.result_path]))
        for spec in specs if spec.result_path in docs]
    if here is not None:
        seen.append(("here (the runs still to do)", dict(here)))
    if not seen:
        return
    first, reference = seen[0]
    advice = "pass --mixed-versions (mixed_versions=True) to put them in one table anyway, or use a new --out"
    for name, versions in seen[1:]:
        if bool(versions) != bool(reference):
            (unknown, _), (known, made) = sorted([(first, reference), (name, versions)], key=lambda nv: bool(nv[1]))
            raise MixedVersionsError(
                f"compare: {unknown} records no package versions (written before crawlies recorded them), {known}: "
                f"{describe_versions(made)}; one table would mix them: {advice}")
        if drift := version_differences(reference, versions):
            what = "; ".join(f"{n} {a} in {first}, {b} {'' if name.startswith('here') else 'in '}{name}"
                             for n, a, b in drift)
            raise MixedVersionsError(f"compare: runs made with different package versions ({what}): {advice}")


def _relative(path: str, out: str | os.PathLike[str]) -> str:
    try:
        return str(Path(path).relative_to(out))
    except ValueError:
        return path


def _load_average() -> float | None:
    """The 1-minute load average (``None`` where the platform has none), recorded with each call's wall time."""
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def _result_path_of(doc: Mapping[str, Any], todo: Sequence[RunSpec]) -> str:
    for spec in todo:
        if spec.key() == doc["key"]:
            return spec.result_path
    raise RuntimeError("compare: a run returned a result for no planned run")


def _resolve(config, overrides: Mapping[str, Any]) -> CompareConfig:
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if config is None or isinstance(config, (str, os.PathLike)):
        if config is None:
            return config_from_table({}, overrides)
        return load_compare_config(config, overrides)
    if not isinstance(config, CompareConfig):
        raise TypeError(f"compare: config: expected a CompareConfig, a TOML path or None, got {type(config).__name__}")
    allowed = [*top_level_keys(), "sections"]
    unknown = sorted(set(overrides) - set(allowed))
    if unknown:
        raise ValueError(f"compare: unknown argument(s) {unknown}; allowed: {allowed}")
    for key in LIST_KEYS:
        if key in overrides:
            overrides[key] = tuple(overrides[key])
    return replace(config, **overrides)
