"""The island model: several GA populations ("islands") evolve side by side and, every few generations,
each sends copies of its best individuals to its neighbour on a ring (Whitley, Rana & Heckendorn 1999;
Cantú-Paz 2000).

Every generation each island runs one GA generation (ask → evaluate on its own problem, i.e. its own
evaluator and device → tell). After generation ``g`` with ``g % migration_interval == 0`` (``g >= 1``),
migration is synchronous: first every island picks its ``migrants`` best, then island ``i``'s migrants
replace the worst of island ``(i + 1) % count`` (the best migrant replaces the worst resident), keeping
their fitness (CPU rollouts are deterministic, so they are not re-evaluated). Island ``i``'s generator
is seeded from ``np.random.SeedSequence(seed).spawn(count)[i]``.

Where the islands live is the pool's business: :class:`LocalIslands` keeps them in this process, and
:class:`crawlies.distributed.RayIslands` puts one on each Ray actor. Both are driven by the same
:func:`run_islands` through :meth:`IslandPool.call`, and islands exchange genomes as JSON, so the two
give identical results for the same seed.

:func:`run_islands` mirrors :func:`crawlies.optim.base.run`: it returns a :class:`~crawlies.optim.base.Result`,
calls callbacks with a :class:`~crawlies.optim.base.Progress` after every generation (its ``optimizer`` is
the :class:`IslandModel`, whose ``state_dict`` holds every island's optimizer state), and resumes from a
:class:`~crawlies.optim.base.RunCheckpoint` to end exactly as the uninterrupted run would.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.limits import LIMITS, check_count
from crawlies.optim.base import (
    Callback,
    IterationRecord,
    Optimizer,
    Progress,
    Result,
    RunCheckpoint,
    Status,
    collect_between_iterations,
    selection_fitness,
)
from crawlies.optim.ga import GeneticAlgorithm
from crawlies.optim.problem import Problem

log = logging.getLogger(__name__)

#: Optimizers an island may run (migration replaces individuals of a population).
ISLAND_OPTIMIZERS = ("ga",)


@dataclass(frozen=True)
class IslandConfig:
    """The island model's settings (the ``[islands]`` section of an evolve configuration).

    Attributes:
        count: Islands (each with its own population of the configured size).
        migration_interval: Migrate after every this many generations.
        migrants: Individuals each island sends to its ring neighbour per migration (0: isolated islands).
    """

    count: int = 2
    migration_interval: int = 5
    migrants: int = 2

    def __post_init__(self) -> None:
        for name, low, limit in (("count", 1, LIMITS.islands), ("migration_interval", 1, LIMITS.generations),
                                 ("migrants", 0, LIMITS.population)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"IslandConfig.{name}: expected an integer >= {low}, got {v!r}")
            check_count(int(v), name=f"IslandConfig.{name}", limit=limit, minimum=low)

    def log_columns(self) -> tuple[str, ...]:
        """Columns an island run adds to ``log.csv``: each island's population best and median."""
        return tuple(f"island_{i}_{stat}" for i in range(self.count) for stat in ("best", "median"))

    def check_run(self, optimizer: str, population: int) -> None:
        """Raise ``ValueError`` unless islands of ``optimizer`` with ``population`` individuals can migrate."""
        if optimizer not in ISLAND_OPTIMIZERS:
            raise ValueError(f"islands: expected optimizer one of {ISLAND_OPTIMIZERS}, got {optimizer!r}")
        if self.migrants >= population:
            raise ValueError(
                f"IslandConfig.migrants: expected fewer than the population ({population}), got {self.migrants}"
            )


def island_seeds(seed: int, count: int) -> list[int]:
    """One 128-bit seed per island, spawned from ``seed`` (independent streams, stable across versions)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    children = np.random.SeedSequence(int(seed)).spawn(count)
    return [int.from_bytes(c.generate_state(4, np.uint32).tobytes(), "little") for c in children]


# -- one island ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IslandStep:
    """What one island reports after a generation (small: it crosses process boundaries).

    Attributes:
        fitness: The island's population fitness after the generation, shape (population,).
        rollouts: Rollouts this generation cost.
        improved_index: Index in this generation's batch of a candidate that became the island's best, else None.
        best_fitness: The island's best fitness so far.
        best_genome: That candidate as JSON (only when ``improved_index`` is set, else None).
        best_metrics: Its metrics (only when ``improved_index`` is set).
        done: Whether the island's GA has spent its generations.
    """

    fitness: NDArray[np.float64]
    rollouts: int
    improved_index: int | None
    best_fitness: float
    best_genome: Any = None
    best_metrics: Mapping[str, float] = field(default_factory=dict)
    done: bool = False


class Island:
    """One population: a :class:`GeneticAlgorithm` and the problem it evaluates on.

    Args:
        problem: The island's problem (its own evaluator, on its own device).
        optimizer: A fresh GA (configured; set up by :meth:`start` or :meth:`load_state_dict`); any other
            optimizer raises ``TypeError``.
    """

    def __init__(self, problem: Problem, optimizer: Optimizer) -> None:
        if not isinstance(optimizer, GeneticAlgorithm):
            raise TypeError(f"Island: optimizer: expected a GeneticAlgorithm, got {type(optimizer).__name__}")
        self.problem = problem
        self.optimizer: GeneticAlgorithm = optimizer

    def start(self, seed: int) -> None:
        self.optimizer.setup(self.problem, seed=seed)

    def state_dict(self) -> dict:
        return self.optimizer.state_dict()

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Raises ``ValueError`` when ``state`` is malformed."""
        self.optimizer.load_state_dict(self.problem, state)

    def is_done(self) -> bool:
        return self.optimizer.done

    def step(self) -> IslandStep:
        """One generation: ask, evaluate, tell."""
        opt, problem = self.optimizer, self.problem
        candidates = opt.ask()
        before = problem.rollouts
        opt.tell(candidates, problem.evaluate(candidates))
        k = opt.last_improved_index
        return IslandStep(
            fitness=np.array(opt.population_fitness(), dtype=np.float64),
            rollouts=problem.rollouts - before,
            improved_index=k,
            best_fitness=opt.best_fitness,
            best_genome=None if k is None else problem.genome_to_json(opt.best_genome),
            best_metrics={} if k is None else problem.metrics_of(k),
            done=opt.done,
        )

    def emigrants(self, count: int) -> list[tuple[Any, float]]:
        """Copies of the ``count`` best individuals (best first, ties by position) as (JSON genome, fitness)."""
        opt = self.optimizer
        order = np.argsort(-selection_fitness(opt.fitness), kind="stable")[:count]
        return [(self.problem.genome_to_json(opt.population[k]), float(opt.fitness[k])) for k in order]

    def immigrate(self, migrants: Sequence[tuple[Any, float]]) -> None:
        """Replace the worst individuals (worst first, ties by position) by ``migrants`` (best first)."""
        opt = self.optimizer
        worst = np.argsort(selection_fitness(opt.fitness), kind="stable")[: len(migrants)]
        for k, (genome, fitness) in zip(worst, migrants, strict=True):
            opt.population[k] = self.problem.genome_from_json(genome)
            opt.fitness[k] = fitness


# -- where the islands live ----------------------------------------------------------------------------------
class IslandPool(Protocol):
    """Islands somewhere (this process, Ray actors), addressed by index."""

    @property
    def count(self) -> int: ...

    def call(self, method: str, args: Sequence[tuple] | None = None) -> list:
        """``getattr(island, method)(*args[i])`` on every island ``i`` (concurrently where the pool can);
        results in island order."""
        ...

    def close(self) -> None: ...


class LocalIslands:
    """Islands in this process, called one after another (each evaluator shards its batch over threads)."""

    def __init__(self, islands: Sequence[Island]) -> None:
        if not islands:
            raise ValueError("LocalIslands: expected at least one island, got none")
        self.islands = list(islands)

    @property
    def count(self) -> int:
        return len(self.islands)

    def call(self, method: str, args: Sequence[tuple] | None = None) -> list:
        args = args if args is not None else [()] * self.count
        return [getattr(island, method)(*a) for island, a in zip(self.islands, args, strict=True)]

    def close(self) -> None:
        self.islands.clear()

    def __enter__(self) -> LocalIslands:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- the driver ----------------------------------------------------------------------------------------------
class IslandModel:
    """The archipelago as the run loop sees it: global best, per-generation record, checkpoints.

    It stands where :func:`~crawlies.optim.base.run` has an optimizer in :class:`~crawlies.optim.base.Progress`
    (``best_genome``, ``best_fitness``, ``last_improved_index``, ``done``, ``state_dict``), but islands
    evolve through :meth:`generation`, not ask/tell.

    Args:
        config: Island settings (``config.count`` must match the pool).
        pool: The islands.
        problem: Decodes genomes for the driver (it evaluates nothing here).
    """

    name = "islands"

    def __init__(self, config: IslandConfig, pool: IslandPool, problem: Problem) -> None:
        if pool.count != config.count:
            raise ValueError(f"IslandModel: pool: expected {config.count} islands (config.count), got {pool.count}")
        self.config, self.pool, self.problem = config, pool, problem
        self.best_genome: Any = None
        self.best_fitness = -math.inf
        self.best_island: int | None = None
        #: Index of the new global best within this generation's batches concatenated in island order, else None.
        self.last_improved_index: int | None = None
        self.generations_done = -1  # last completed generation
        self._done = False

    @property
    def done(self) -> bool:
        return self._done

    @property
    def stop_reason(self) -> str:
        return f"{self.generations_done} generations completed on {self.config.count} islands" if self.done else ""

    def start(self, seed: int) -> None:
        self.pool.call("start", [(s,) for s in island_seeds(seed, self.config.count)])
        self.best_genome, self.best_fitness, self.best_island = None, -math.inf, None
        self.last_improved_index, self.generations_done, self._done = None, -1, False

    def state_dict(self) -> dict:
        best = None
        if self.best_genome is not None:
            best = {"genome": self.problem.genome_to_json(self.best_genome), "fitness": self.best_fitness,
                    "island": self.best_island}
        return {
            "name": self.name,
            "config": asdict(self.config),
            "generation": self.generations_done,
            "best": best,
            "islands": self.pool.call("state_dict"),
        }

    def load_state_dict(self, problem: Problem, state: Mapping[str, Any]) -> None:
        """Restore a :meth:`state_dict` into the pool; raises ``ValueError`` when malformed or for other settings."""
        if state.get("name") != self.name:
            raise ValueError(f"island state: name: expected {self.name!r}, got {state.get('name')!r}")
        try:
            if IslandConfig(**state["config"]) != self.config:
                raise ValueError(f"island state: config: expected {asdict(self.config)}, got {state['config']}")
            islands = list(state["islands"])
            if len(islands) != self.config.count:
                raise ValueError(f"island state: islands: expected {self.config.count}, got {len(islands)}")
            best = state["best"]
            self.problem = problem
            self.best_genome = None if best is None else problem.genome_from_json(best["genome"])
            self.best_fitness = -math.inf if best is None else float(best["fitness"])
            self.best_island = None if best is None else int(best["island"])
            self.generations_done = int(state["generation"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"island state: malformed: {exc!r}") from exc
        self.pool.call("load_state_dict", [(s,) for s in islands])
        self.last_improved_index = None
        self._done = all(self.pool.call("is_done"))

    def generation(self) -> tuple[list[IslandStep], dict[str, float] | None]:
        """Run one generation on every island, then migrate when due.

        Returns:
            Each island's step, and the metrics of a new global best (None when the best did not change).
        """
        steps: list[IslandStep] = self.pool.call("step")
        self.generations_done += 1
        self.last_improved_index, new_metrics, offset = None, None, 0
        for i, s in enumerate(steps):  # strictly better only: ties go to the lower island
            if s.improved_index is not None and s.best_fitness > self.best_fitness:
                self.best_genome = self.problem.genome_from_json(s.best_genome)
                self.best_fitness, self.best_island = s.best_fitness, i
                self.last_improved_index, new_metrics = offset + s.improved_index, dict(s.best_metrics)
            offset += s.rollouts
        self._done = all(s.done for s in steps)
        g, c = self.generations_done, self.config
        if c.count > 1 and c.migrants > 0 and g >= 1 and g % c.migration_interval == 0:
            outgoing = self.pool.call("emigrants", [(c.migrants,)] * c.count)
            self.pool.call("immigrate", [(outgoing[(i - 1) % c.count],) for i in range(c.count)])
            log.debug("generation %d: migrated %d individuals along the ring of %d islands", g, c.migrants, c.count)
        return steps, new_metrics


def _finite_stats(f: NDArray[np.float64]) -> tuple[float, float, float]:
    f = f[np.isfinite(f)]
    return (float(np.median(f)), float(f.mean()), float(f.std())) if f.size else (math.nan,) * 3


def _record(model: IslandModel, steps: Sequence[IslandStep], rollouts: int, wall: float, metrics) -> IterationRecord:
    """The trace entry: global best so far, statistics over all islands' populations, per-island columns."""
    median, mean, std = _finite_stats(np.concatenate([s.fitness for s in steps]))
    extra: dict[str, float] = {}
    for i, s in enumerate(steps):
        extra[f"island_{i}_best"] = float(np.max(selection_fitness(s.fitness)))
        extra[f"island_{i}_median"] = _finite_stats(s.fitness)[0]
    return IterationRecord(
        iteration=model.generations_done,
        best=model.best_fitness,
        median=median,
        mean=mean,
        std=std,
        rollouts=rollouts,
        wall_seconds=wall,
        best_metrics=dict(metrics),
        extra=extra,
    )


def run_islands(
    problem: Problem,
    model: IslandModel,
    *,
    seed: int | None = None,
    callbacks: Sequence[Callback] = (),
    resume: RunCheckpoint | None = None,
) -> Result:
    """Evolve every island until their GAs are done or a callback stops the run.

    Args:
        problem: Decodes genomes for callbacks (the islands evaluate on their own problems).
        model: The islands and their settings.
        seed: Seeds the islands (required unless resuming).
        callbacks: Called after every generation with a :class:`Progress`; a truthy return stops the run.
        resume: Continue from this checkpoint (its ``optimizer_state`` is an :meth:`IslandModel.state_dict`).
    """
    if resume is None:
        if seed is None:
            raise ValueError("seed: expected an integer >= 0 for a fresh run, got None")
        model.start(seed)
        trace: list[IterationRecord] = []
        rollouts, base_wall, best_metrics = 0, 0.0, {}
    else:
        model.load_state_dict(problem, resume.optimizer_state)
        trace = list(resume.trace)
        rollouts, base_wall, best_metrics = resume.rollouts, resume.wall_seconds, dict(resume.best_metrics)
        log.info("resuming %d islands after generation %d", model.config.count, resume.iteration)
    start = time.perf_counter()
    with collect_between_iterations() as after_iteration:
        while True:
            if model.done:
                status, message = Status.OPTIMIZER_DONE, model.stop_reason
                break
            steps, new_metrics = model.generation()
            rollouts += sum(s.rollouts for s in steps)
            best_metrics = new_metrics if new_metrics is not None else best_metrics
            record = _record(model, steps, rollouts, base_wall + time.perf_counter() - start, best_metrics)
            trace.append(record)
            progress = Progress(record, problem, model, tuple(trace), dict(best_metrics))  # type: ignore[arg-type]
            stop = any([bool(cb(progress)) for cb in callbacks])
            after_iteration(record.iteration)
            if stop:
                status = Status.STOPPED_BY_CALLBACK
                message = f"stopped by a callback after generation {record.iteration}"
                break
    return Result(
        status=status,
        message=message,
        best_genome=model.best_genome,
        best_fitness=model.best_fitness,
        best_metrics=dict(best_metrics),
        trace=tuple(trace),
        rollouts=rollouts,
        wall_seconds=base_wall + time.perf_counter() - start,
    )

