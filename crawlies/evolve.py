"""``crawlies.evolve``: evolve a controller for a creature, with a resumable run directory (its ``best.json``
is :mod:`crawlies.replays`' to write and replay).

Heavy modules (Warp, the optimizers) load inside the functions, so ``import crawlies`` stays fast.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeGuard

from crawlies.replays import best_document
from crawlies.run_limits import check_run_limits
from crawlies.runs import (
    CheckpointError,
    EvolveConfig,
    RunDirectory,
    WriteBehind,
    build_config,
    read_config_file,
    resume_config,
    trace_line,
    trace_text,
)

if TYPE_CHECKING:
    from crawlies.creatures.spec import CreatureSpec
    from crawlies.optim.base import IterationRecord, Progress, RunCheckpoint, Status
    from crawlies.optim.genomes import Program
    from crawlies.optim.problem import ControllerProblem

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvolveResult:
    """What :func:`evolve` returns.

    Attributes:
        config: The resolved configuration.
        program: The best controller program found.
        genome: Its genome (the program, or the CPG's unit-box vector).
        fitness: Its fitness (task units; higher is better).
        metrics: Its score metrics (distance [m], body_lengths, height_gain [m], work [J], failed).
        trace: One record per generation (generation 0 is the random initial population).
        status: Why the run ended.
        message: The same for humans.
        rollouts: Rollouts spent in total (across resumes).
        wall_seconds: Wall time in total [s] (across resumes).
        run_dir: The run directory, or ``None`` when nothing was written.
        files: Name -> path of the files written (``config``, ``log``, ``best``, ``checkpoint``).
        resumed_from: The checkpoint the run resumed from, if any.
        skipped_checkpoints: Newer checkpoints that could not be used, with the reason.
        creature_name: The creature's own name (``config.creature`` is ``creature.toml`` for one stored in
            the run directory).
    """

    config: EvolveConfig
    program: Program
    genome: Any
    fitness: float
    metrics: Mapping[str, float]
    trace: tuple[IterationRecord, ...]
    status: Status
    message: str
    rollouts: int
    wall_seconds: float
    run_dir: Path | None = None
    files: Mapping[str, Path] = field(default_factory=dict)
    resumed_from: Path | None = None
    skipped_checkpoints: tuple[tuple[Path, str], ...] = ()
    creature_name: str = ""


@dataclass(frozen=True)
class RunStart:
    """What :func:`evolve`'s ``on_start`` hook sees once every check has passed, before the first generation.

    Attributes:
        config: The resolved configuration.
        creature_name: The creature's own name.
        run_dir: The run directory, or ``None`` when nothing is written.
        resumed_from: The checkpoint the run continues from, if any.
        next_generation: The first generation to be evaluated now (0 for a new run).
    """

    config: EvolveConfig
    creature_name: str
    run_dir: Path | None = None
    resumed_from: Path | None = None
    next_generation: int = 0

    @property
    def iterations(self) -> int:
        """Batches the run evaluates after the first (``config.planned_iterations()``)."""
        return self.config.planned_iterations()

    def describe(self) -> str:
        """One line for people: what runs, how much of it, where, and into which directory."""
        cfg = self.config
        count = f"{cfg.islands.count} islands of {cfg.population}" if cfg.islands else f"{cfg.population}"
        what = f"{self.creature_name} / {cfg.task.label} / {cfg.controller} ({cfg.optimizer})"
        line = (f"resuming {what} at generation {self.next_generation}" if self.resumed_from else f"evolving {what}")
        line += f": {count} individuals x {cfg.generations} generations of {cfg.seconds:g} s on {cfg.device}"
        if self.run_dir is not None:
            line += f" into {self.run_dir}"
        return line


def evolve(
    creature: str | os.PathLike[str] | CreatureSpec | None = None,
    *,
    task: str | Mapping[str, Any] | None = None,
    controller: str | None = None,
    optimizer: str | None = None,
    population: int | None = None,
    generations: int | None = None,
    seed: int | None = None,
    device: str | None = None,
    out: str | os.PathLike[str] | None = None,
    resume: bool = False,
    config: str | os.PathLike[str] | None = None,
    seconds: float | None = None,
    islands: int | None = None,
    migration_interval: int | None = None,
    migrants: int | None = None,
    ray: str | bool | None = None,
    sections: Mapping[str, Mapping[str, Any]] | None = None,
    callbacks: Sequence[Callable[[Progress], bool | None]] = (),
    on_start: Callable[[RunStart], None] | None = None,
) -> EvolveResult:
    """Evolve a controller for ``creature`` on ``task``.

    Every argument left ``None`` comes from the ``config`` TOML file when given, else its default:
    task ``"walk"``, controller ``"opcodes"``, optimizer ``"ga"``, population 64, generations 250,
    seed 0, seconds 10.0, device automatic (CUDA when present).

    Args:
        creature: Built-in name, creature file path, or a :class:`CreatureSpec`.
        task: Task name (``walk``, ``walk-efficient``, ``jump``, ``climb``, ``reach``, or a natural-gait task:
            ``natural-walk``, ``run``, ``turn-left``, ``turn-right``), ``NAME:KEY=VALUE...``, or a task table.
        controller: ``"opcodes"``, ``"trees"``, ``"cpg"`` or ``"gait"`` (legged creatures: one stroke shared by
            every leg, shifted per leg; :mod:`crawlies.optim.genomes.gait`).
        optimizer: ``"ga"``.
        population: Individuals per generation (>= 2).
        generations: Generations after the random initial population.
        seed: Seed; on the CPU the same seed gives the same run, bit for bit.
        device: Warp device.
        out: Run directory (config.toml, log.csv, best.json, checkpoints/); ``None`` writes nothing.
        resume: Continue the run in ``out`` from its newest valid checkpoint; it then ends exactly as
            the uninterrupted run would (CPU). Only ``generations`` and ``device`` may change.
        config: A TOML configuration file (see :class:`crawlies.runs.EvolveConfig`); unknown keys are errors.
        seconds: Evaluation duration [s].
        islands: Island-model GA with this many islands of ``population`` each (``[islands] count``).
        migration_interval: Islands send migrants to their ring neighbour every this many generations.
        migrants: Individuals each island sends per migration (its best; they replace the neighbour's worst).
        ray: Run the islands on Ray, one actor each: ``True`` (Ray's discovery, else a new local cluster),
            ``"auto"``, ``"local"`` or a cluster address (see :func:`crawlies.distributed.connect`). The
            result is the same as in-process islands (CPU).
        sections: Config tables by name (``{"cmaes": {"stagnation": 30}, "gait": {...}}``: the optimizer's
            and the ``gait``, ``cpg``, ``opcodes``, ``trees``, ``run`` sections), set field by field on top of the
            config file's for a new run; on ``resume`` they must equal the run's.
        callbacks: Called after every generation with a :class:`crawlies.optim.Progress`; a truthy
            return stops the run (resumable).
        on_start: Called once with a :class:`RunStart` after every check has passed, just before the first
            generation (which also loads or compiles the kernels), so a long run can say it has begun.

    Raises:
        ValueError: bad input, naming the field, the expected and the actual value.
    """
    spec_given = creature if _is_spec(creature) else None
    overrides = _overrides(creature, task=task, controller=controller, optimizer=optimizer, population=population,
                           generations=generations, seed=seed, device=device, seconds=seconds, islands=islands,
                           migration_interval=migration_interval, migrants=migrants,
                           sections=sections)
    cfg, spec, problem, rundir = _prepare(spec_given, overrides, out=out, resume=resume, config=config, ray=ray)
    checkpoint, resumed_from, skipped = None, None, ()
    trace_lines: list[str] = []  # trace.jsonl's lines when the run starts (a resumed run's, from its checkpoint)
    if rundir is not None:
        if resume:
            checkpoint, resumed_from, skipped = _find_checkpoint(rundir, cfg, spec, problem)
        else:
            rundir.create()
            cfg = _store_creature(rundir, cfg, spec, given=spec_given is not None)
        rundir.write_config(cfg)
        rundir.write_log(checkpoint.trace if checkpoint else ())
        trace_lines = [trace_line(r) for r in checkpoint.trace] if checkpoint else []
        rundir.write_trace(trace_lines)
    if on_start is not None:
        on_start(RunStart(config=cfg, creature_name=spec.name, run_dir=rundir.path if rundir is not None else None,
                          resumed_from=resumed_from, next_generation=checkpoint.iteration + 1 if checkpoint else 0))
    return _run(cfg, spec, problem, rundir, checkpoint, callbacks, resumed_from, skipped, ray=ray,
                trace_lines=trace_lines)


def check_config(
    creature: str | os.PathLike[str] | CreatureSpec | None = None,
    *,
    out: str | os.PathLike[str] | None = None,
    resume: bool = False,
    config: str | os.PathLike[str] | None = None,
    **settings: Any,
) -> EvolveConfig:
    """What :func:`evolve` with the same arguments would run, without running or writing anything.

    Makes every check that ``evolve`` makes before its first generation (the creature, every key and value,
    the optimizer and controller pairing, an ``out`` that already holds a run, the stable time step, which
    it logs as a warning) and returns the fully resolved configuration (``.to_toml()`` is the run's
    ``config.toml``).

    Args:
        creature, out, resume, config: As for :func:`evolve`.
        settings: ``evolve``'s other keywords (``task``, ``controller``, ``population``, ...; not ``callbacks``).

    Raises:
        ValueError: bad input, as ``evolve`` raises it.
        TypeError: a keyword ``evolve`` does not take.
    """
    spec_given = creature if _is_spec(creature) else None
    ray = settings.pop("ray", None)
    cfg, _, _, rundir = _prepare(spec_given, _overrides(creature, **settings), out=out, resume=resume,
                                 config=config, ray=ray)
    if rundir is not None and not resume:
        cfg = _stored_config(rundir, cfg, given=spec_given is not None)
    return cfg


def _overrides(creature, *, task=None, controller=None, optimizer=None, population=None, generations=None,
               seed=None, device=None, seconds=None, islands=None, migration_interval=None,
               migrants=None, sections=None) -> dict[str, Any]:
    """``evolve``'s keywords as configuration overrides (``None``: from the config file or the default)."""
    return {
        "creature": creature.name if _is_spec(creature) else None if creature is None else str(creature),
        "task": task,
        "controller": controller,
        "optimizer": optimizer,
        "population": population,
        "generations": generations,
        "seed": seed,
        "device": device,
        "seconds": seconds,
        "islands": {"count": islands, "migration_interval": migration_interval, "migrants": migrants},
        "sections": sections,
    }


def _prepare(spec_given, overrides, *, out, resume, config, ray):
    """The checked configuration, creature, problem and run directory (not yet created) of a run."""
    if ray:
        from crawlies.distributed import require_ray

        require_ray()
    rundir = RunDirectory(out) if out is not None else None
    if resume:
        cfg = _resume_config(rundir, config, overrides, spec_given)
    else:
        if rundir is not None:
            rundir.check_free()
        cfg = _new_config(config, overrides)
    if ray and cfg.islands is None:
        raise ValueError("ray: expected an island run (islands >= 2); one population runs in this process")
    spec = spec_given if spec_given is not None else _load_creature(cfg)
    problem = _make_problem(cfg, spec)
    source = str(rundir.config_path) if resume and rundir is not None else str(config or "evolve")
    check_run_limits(cfg, problem.evaluator, source=source)
    from crawlies.kernels.stability import step_stability

    stability = step_stability(spec, problem.evaluator.options)
    if not stability.stable:
        log.warning("%s: %s", spec.name, stability.message())
    return replace(cfg, device=problem.evaluator.device), spec, problem, rundir


def _is_spec(x: Any) -> TypeGuard[CreatureSpec]:
    from crawlies.creatures.spec import CreatureSpec

    return isinstance(x, CreatureSpec)


def _new_config(config_path, overrides) -> EvolveConfig:
    if config_path is None:
        return build_config({}, overrides, source="evolve")
    path = Path(config_path)
    return build_config(read_config_file(path), overrides, source=str(path), base_dir=path.parent)


def _resume_config(rundir: RunDirectory | None, config_path, overrides, spec_given) -> EvolveConfig:
    if rundir is None:
        raise ValueError("resume: expected out=<run directory> to resume, got none")
    if config_path is not None:
        raise ValueError(
            f"resume: the run's own {rundir.config_path} is used; expected no config file, got {config_path}"
        )
    if not rundir.holds_run():
        raise ValueError(f"resume: {rundir.path} holds no run to resume (no config.toml)")
    source = str(rundir.config_path)
    stored = build_config(read_config_file(rundir.config_path), source=source, base_dir=rundir.path)
    if spec_given is not None or (overrides.get("creature") not in (None, stored.creature)):
        given = spec_given
        if given is None:
            given = _load_creature(replace(stored, creature=overrides["creature"]))
        if given != _load_creature(stored):
            raise ValueError(f"{source}: creature: the run was started with {stored.creature!r}, got a different one")
    overrides = {k: v for k, v in overrides.items() if k != "creature"}
    return resume_config(stored, overrides, source=source)


def _load_creature(cfg: EvolveConfig) -> CreatureSpec:
    from crawlies.creatures.format import load_creature
    from crawlies.creatures.library import BUILTIN_CREATURES

    name = cfg.creature
    if name in BUILTIN_CREATURES:
        return load_creature(name)
    path = Path(name)
    if not path.is_absolute() and (Path(cfg.base_dir) / path).exists():
        path = Path(cfg.base_dir) / path
    return load_creature(path)


def _stored_config(rundir: RunDirectory, cfg: EvolveConfig, *, given: bool) -> EvolveConfig:
    """``cfg`` as a new run in ``rundir`` stores it: a non-built-in creature is named by its copy there."""
    from crawlies.creatures.library import BUILTIN_CREATURES

    if not given and cfg.creature in BUILTIN_CREATURES:
        return cfg
    return replace(cfg, creature=rundir.creature_path.name, base_dir=str(rundir.path))


def _store_creature(rundir: RunDirectory, cfg: EvolveConfig, spec: CreatureSpec, *, given: bool) -> EvolveConfig:
    """Copy a non-built-in creature into the run directory, so ``config.toml`` stays loadable."""
    from crawlies.creatures.format import save_creature

    stored = _stored_config(rundir, cfg, given=given)
    if stored is not cfg:
        save_creature(spec, rundir.creature_path)
    return stored


def _make_problem(cfg: EvolveConfig, spec: CreatureSpec) -> ControllerProblem:
    from crawlies.kernels.loop_fitness import make_evaluator
    from crawlies.optim.problem import ControllerProblem

    evaluator = make_evaluator(spec, cfg.task, options=cfg.sim, seconds=cfg.seconds, device=cfg.device)
    from crawlies.optim.problem import VECTOR_CONTROLLERS

    if cfg.controller in VECTOR_CONTROLLERS:  # with gradients from the differentiable rollout, for the optimizers
        from crawlies.optim.parameter_problem import CpgParameterProblem  # that use them

        return CpgParameterProblem(evaluator, cpg=cfg.cpg, controller=cfg.controller, gait=cfg.gait)
    return ControllerProblem(evaluator, cfg.controller, opcodes=cfg.opcodes, trees=cfg.trees, cpg=cfg.cpg)


def _creature_digest(spec: CreatureSpec) -> str:
    from crawlies.creatures.format import spec_to_dict

    return hashlib.sha256(json.dumps(spec_to_dict(spec), sort_keys=True).encode()).hexdigest()


# -- checkpoints -------------------------------------------------------------------------------------------
def _find_checkpoint(rundir: RunDirectory, cfg: EvolveConfig, spec: CreatureSpec, problem: ControllerProblem):
    """The newest usable checkpoint, as (checkpoint, path, skipped newer ones with reasons)."""
    from crawlies.optim import make_optimizer
    from crawlies.optim.base import RunCheckpoint

    found = rundir.checkpoints()
    if not found:
        log.warning("resume: %s has no checkpoint yet; starting the run from the beginning", rundir.path)
        return None, None, ()
    skipped: list[tuple[Path, str]] = []
    for generation, path in reversed(found):
        try:
            payload = rundir.read_checkpoint(path)
            if payload.get("config_digest") != cfg.digest() or payload.get("creature_digest") != _creature_digest(spec):
                raise CheckpointError(f"checkpoint {path} was written by a different configuration or creature")
            checkpoint = RunCheckpoint.from_dict(payload["run"])
            if cfg.islands is None:
                make_optimizer(cfg.optimizer, cfg.optimizer_config).load_state_dict(problem, checkpoint.optimizer_state)
            else:
                _check_island_state(cfg, spec, problem, checkpoint.optimizer_state)
        except (CheckpointError, ValueError, KeyError, TypeError) as exc:
            reason = str(exc) if isinstance(exc, CheckpointError) else f"checkpoint {path} is invalid: {exc}"
            skipped.append((path, reason))
            continue
        for _, reason in skipped:
            log.warning("%s; resuming from %s (generation %d) instead", reason, path.name, generation)
        _warn_if_other_versions(path, payload)
        return checkpoint, path, tuple(skipped)
    reasons = "; ".join(reason for _, reason in skipped)
    raise ValueError(f"resume: no usable checkpoint in {rundir.checkpoint_dir}: {reasons}")


def _warn_if_other_versions(path: Path, payload: Mapping[str, Any]) -> None:
    """Say so when a checkpoint was written under other package versions: the run resumes, but need not end as
    the uninterrupted one would have (``best.json`` records the versions of the process that writes it)."""
    from crawlies.optim.versions import drift_from_here

    if drift := drift_from_here(payload):
        log.warning("resume: %s was written with %s; the resumed run need not end as an uninterrupted one", path,
                    ", ".join(drift))


def _check_island_state(cfg: EvolveConfig, spec: CreatureSpec, problem: ControllerProblem, state) -> None:
    from crawlies.distributed import island_pool
    from crawlies.optim.islands import IslandModel, IslandProblem

    if cfg.islands is None:
        raise ValueError("islands: expected an island configuration (count >= 2), got none")
    with island_pool(cfg, spec, problem) as pool:
        IslandModel(cfg.islands).load_state_dict(IslandProblem(pool, problem), state)


def _run(cfg, spec, problem, rundir, checkpoint: RunCheckpoint | None, callbacks, resumed_from, skipped, *, ray=None,
         trace_lines: Sequence[str] = ()):
    from crawlies import runs
    from crawlies.optim import make_optimizer, run

    files: dict[str, Path] = {}
    evaluator = problem.evaluator
    deferred = runs.WRITE_BEHIND if runs.WRITE_BEHIND is not None else evaluator.device.startswith("cuda")
    writes = WriteBehind(deferred=deferred)
    evaluator.on_wait = writes.drain if deferred else None
    writers = []
    if rundir is not None:
        files = {"config": rundir.config_path, "log": rundir.log_path, "trace": rundir.trace_path,
                 "best": rundir.best_path}
        writers.append(_RunWriter(rundir, cfg, spec, problem, files, writes, trace_lines))
    callbacks = [*writers, _warn_if_all_failed, *callbacks]
    # Every queued write is on disk when the run returns or raises.
    with writes, contextlib.ExitStack() as stack:
        stack.callback(setattr, evaluator, "on_wait", None)
        if cfg.islands is None:
            optimizer = make_optimizer(cfg.optimizer, cfg.optimizer_config)
            result = run(problem, optimizer, seed=cfg.seed, callbacks=callbacks, resume=checkpoint)
        else:
            from crawlies.distributed import island_pool
            from crawlies.optim.islands import IslandModel, IslandProblem

            with island_pool(cfg, spec, problem, ray=ray) as pool:
                result = run(IslandProblem(pool, problem), IslandModel(cfg.islands), seed=cfg.seed,
                             callbacks=callbacks, resume=checkpoint)
    if result.best_genome is None:
        raise RuntimeError("evolve: every fitness was NaN; no best genome")  # the evaluator never returns NaN
    if rundir is not None:
        doc = best_document(cfg, spec, problem, result.best_genome, result.best_fitness, result.best_metrics)
        rundir.write_best(doc)
    return EvolveResult(
        config=cfg,
        program=problem.decode(result.best_genome),
        genome=result.best_genome,
        fitness=result.best_fitness,
        metrics=dict(result.best_metrics),
        trace=result.trace,
        status=result.status,
        message=result.message,
        rollouts=result.rollouts,
        wall_seconds=result.wall_seconds,
        run_dir=rundir.path if rundir is not None else None,
        files=files,
        resumed_from=resumed_from,
        skipped_checkpoints=skipped,
        creature_name=spec.name,
    )


def _warn_if_all_failed(progress: Progress) -> None:
    """Run-loop callback: say so when even the best of the first iteration failed (so every rollout did: a
    failed world scores below any that did not) — the run goes on, but its fitness is the failure penalty."""
    record = progress.record
    if record.iteration == 0 and record.best_metrics.get("failed"):
        log.warning("every rollout of the first generation failed (the simulation blew up or left its bounds); "
                    "check the creature with `crawlies creatures validate` and the [sim] settings")


class _RunWriter:
    """The run-loop callback that keeps the run directory current: log row, checkpoint, best.json.

    What is written is taken from the run here; encoding and writing it is left to ``writes`` (a
    :class:`~crawlies.runs.WriteBehind`), which on a GPU does it during the next generation's kernel."""

    def __init__(self, rundir: RunDirectory, cfg: EvolveConfig, spec, problem, files: dict[str, Path],
                 writes: WriteBehind, trace_lines: Sequence[str] = ()) -> None:
        self.rundir, self.cfg, self.spec, self.problem, self.files = rundir, cfg, spec, problem, files
        self.writes = writes
        from crawlies.optim.versions import version_fields

        # the versions too, so that a resume under other versions says so (_warn_if_other_versions)
        self.checkpoint_fields = {"config_digest": cfg.digest(), "creature_digest": _creature_digest(spec),
                                  **version_fields()}
        self.last_checkpoint: float | None = None  # time.monotonic() when the last checkpoint was due
        # trace.jsonl as the queued writes leave it (``trace_lines``: its lines when the run starts): line count
        # and running SHA-256, so a checkpoint's digest of it costs nothing however long the trace.
        self.trace_count = len(trace_lines)
        self.trace_hash = hashlib.sha256(trace_text(trace_lines).encode())

    def __call__(self, progress: Progress) -> None:
        record, opt = progress.record, progress.optimizer
        self.writes.flush()  # the last generation's writes, if the evaluator's hook has not done them
        self.writes.submit(self.rundir.append_log, record)
        lines = [trace_line(r) for r in progress.trace[self.trace_count :]]
        self.trace_hash.update(trace_text(lines).encode())
        self.trace_count = len(progress.trace)
        self.writes.submit(self.rundir.append_trace, lines)
        if opt.last_improved_index is not None:
            doc = best_document(
                self.cfg, self.spec, self.problem, opt.best_genome, opt.best_fitness, progress.best_metrics
            )
            self.writes.submit(self.rundir.write_best, doc)
        if self._checkpoint_due(record.iteration, opt.done):
            trace = {"trace_count": self.trace_count, "trace_sha256": self.trace_hash.hexdigest()}
            payload = {**self.checkpoint_fields, "run": progress.checkpoint().to_dict(trace=False) | trace}
            keep = self.cfg.run.keep_checkpoints
            self.writes.submit(self.rundir.save_checkpoint, record.iteration, payload, keep=keep)
            self.files["checkpoint"] = self.rundir.checkpoint_path(record.iteration)
            self.last_checkpoint = time.monotonic()

    def _checkpoint_due(self, iteration: int, done: bool) -> bool:
        run = self.cfg.run
        if done:
            return True
        if iteration % run.checkpoint_every != 0:
            return False
        if run.checkpoint_seconds is None or self.last_checkpoint is None:  # the first due in this process
            return True
        return time.monotonic() - self.last_checkpoint >= run.checkpoint_seconds
