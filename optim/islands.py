"""The island model: several GA populations ("islands") evolve side by side and, every few generations,
each sends copies of its best individuals to its neighbour on a ring (Whitley, Rana & Heckendorn 1999;
Cantú-Paz 2000).

Every generation each island runs one GA generation: the island model asks every island's GA for its
batch, each island evaluates its own part (on its own problem, i.e. its own evaluator and device), and
the island model tells every island its part's fitness. After generation ``g`` with
``g % migration_interval == 0`` (``g >= 1``), migration is synchronous: first every island picks its
``migrants`` best, then island ``i``'s migrants replace the worst of island ``(i + 1) % count`` (the best
migrant replaces the worst resident), keeping their fitness (CPU rollouts are deterministic, so they are
not re-evaluated). Island ``i``'s generator is seeded from ``np.random.SeedSequence(seed).spawn(count)[i]``.

The archipelago runs on the one run loop, :func:`crawlies.optim.base.run`: :class:`IslandProblem` is the
problem (it evaluates a batch island by island) and :class:`IslandModel` the optimizer (it asks and tells
the islands' GAs, and migrates inside ``tell``), so budgets, callbacks, the trace, checkpoints and resume
are the loop's::

    run(IslandProblem(pool, problem), IslandModel(config), seed=seed, callbacks=callbacks)

Where the islands live is the pool's business: :class:`LocalIslands` keeps them in this process, and
:class:`crawlies.distributed.RayIslands` puts one on each Ray actor. Both are addressed through
:meth:`IslandPool.call`; migrants travel as JSON and batches exactly as the islands' GAs made them (Ray
pickles them), so the two give identical results for the same seed.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.limits import LIMITS, check_count
from crawlies.optim.base import Optimizer, selection_fitness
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

    def migrates_after(self, generation: int) -> bool:
        """Whether migration follows generation ``generation`` (0 is the initial population)."""
        return self.count > 1 and self.migrants > 0 and generation >= 1 and generation % self.migration_interval == 0


def island_seeds(seed: int, count: int) -> list[int]:
    """One 128-bit seed per island, spawned from ``seed`` (independent streams, stable across versions)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    children = np.random.SeedSequence(int(seed)).spawn(count)
    return [int.from_bytes(c.generate_state(4, np.uint32).tobytes(), "little") for c in children]


# -- one island ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class IslandStatus:
    """What an island reports after it is started, restored or told (small: it crosses process boundaries).

    Attributes:
        fitness: The island's population fitness, shape (population,) (empty before its first generation).
        next_batch_size: Size of the batch its GA asks next.
        done: Whether its GA has spent its generations.
    """

    fitness: NDArray[np.float64]
    next_batch_size: int
    done: bool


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

    def start(self, seed: int) -> IslandStatus:
        self.optimizer.setup(self.problem, seed=seed)
        return self.status()

    def status(self) -> IslandStatus:
        opt = self.optimizer
        return IslandStatus(np.array(opt.population_fitness(), dtype=np.float64), opt.next_batch_size, opt.done)

    def state_dict(self) -> dict:
        return self.optimizer.state_dict()

    def load_state_dict(self, state: Mapping[str, Any]) -> IslandStatus:
        """Raises ``ValueError`` when ``state`` is malformed."""
        self.optimizer.load_state_dict(self.problem, state)
        return self.status()

    def ask(self) -> list | NDArray[np.float64]:
        return self.optimizer.ask()

    def evaluate(self, genomes: Sequence | NDArray[np.float64]) -> tuple[NDArray[np.float64], dict[str, NDArray]]:
        """Fitness of ``genomes`` on this island's problem, and their metrics (name -> shape (batch,))."""
        fitness = self.problem.evaluate(genomes)
        return fitness, dict(self.problem.last_metrics)

    def tell(self, genomes: Sequence | NDArray[np.float64], fitness: NDArray[np.float64]) -> IslandStatus:
        self.optimizer.tell(genomes, fitness)
        return self.status()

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


# -- the archipelago on the run loop -------------------------------------------------------------------------
class IslandBatch(list):
    """One generation's batch of every island, as one list of genomes in island order; :attr:`parts` keeps
    island ``i``'s part as its GA asked it (a list of genomes, or a ``(batch, dimension)`` array).

    Args:
        parts: One batch per island, in island order.
    """

    def __init__(self, parts: Sequence[Sequence | NDArray[np.float64]]) -> None:
        super().__init__(genome for part in parts for genome in part)
        self.parts = tuple(parts)
        #: Where each island's part starts in the list, and where the last ends: shape (islands + 1,).
        self.bounds = np.cumsum([0, *(len(part) for part in self.parts)])

    def island_of(self, index: int) -> int:
        """The island whose part holds genome ``index``."""
        return int(np.searchsorted(self.bounds, index, side="right")) - 1

    def split(self, values: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        """``values`` (one per genome, shape (batch,)) cut into the islands' parts."""
        return [values[a:b] for a, b in zip(self.bounds[:-1], self.bounds[1:], strict=True)]


class IslandProblem(Problem):
    """The islands as one problem: an :class:`IslandBatch` is evaluated part by part, each on its island's own
    problem (its evaluator and device), and counts its rollouts; genomes convert through ``problem``.

    Args:
        pool: The islands.
        problem: The islands' problem as this process sees it (genome kind, bounds and JSON codec; it
            evaluates nothing here).
    """

    def __init__(self, pool: IslandPool, problem: Problem) -> None:
        super().__init__()
        self.pool, self.codec = pool, problem
        self.genome_kind = problem.genome_kind
        self.dimension, self.lower, self.upper = problem.dimension, problem.lower, problem.upper

    def genome_to_json(self, genome: Any) -> Any:
        return self.codec.genome_to_json(genome)

    def genome_from_json(self, data: Any) -> Any:
        return self.codec.genome_from_json(data)

    def _score(self, genomes):
        if not isinstance(genomes, IslandBatch) or len(genomes.parts) != self.pool.count:
            raise TypeError(f"IslandProblem: evaluate: expected an IslandBatch of {self.pool.count} parts "
                            f"(IslandModel.ask), got {type(genomes).__name__}")
        scored = self.pool.call("evaluate", [(part,) for part in genomes.parts])
        fitness = np.concatenate([np.asarray(f, dtype=np.float64) for f, _ in scored])
        metrics = {k: np.concatenate([np.asarray(m[k], dtype=np.float64) for _, m in scored]) for k in scored[0][1]}
        return fitness, metrics


class IslandModel(Optimizer):
    """The island model as an optimizer over an :class:`IslandProblem`: ``ask`` collects every island's batch,
    ``tell`` tells each island its part's fitness and then migrates when due.

    Its best is the best genome any island was told (ties: the lower island). It draws no random numbers
    itself (each island's GA has its own generator), so its checkpoint (:meth:`state_dict`) holds its settings,
    the generation, the best with its island, and every island's GA state.

    Args:
        config: Island settings (``config.count`` must match the problem's pool).
    """

    name = "islands"

    def __init__(self, config: IslandConfig) -> None:
        super().__init__()
        self.config = config
        #: The island whose candidate is the best so far (None before one).
        self.best_island: int | None = None
        self.generations_done = -1  # last completed generation
        self._statuses: list[IslandStatus] = []

    @property
    def pool(self) -> IslandPool:
        """The bound problem's islands; ``RuntimeError`` before :meth:`setup` or :meth:`load_state_dict`."""
        return self._islands(self.problem).pool

    def _islands(self, problem: Problem) -> IslandProblem:
        if not isinstance(problem, IslandProblem):
            raise TypeError(f"IslandModel: problem: expected an IslandProblem, got {type(problem).__name__}")
        if problem.pool.count != self.config.count:
            raise ValueError(f"IslandModel: pool: expected {self.config.count} islands (config.count), "
                             f"got {problem.pool.count}")
        return problem

    # -- what the run loop reads -------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return bool(self._statuses) and all(s.done for s in self._statuses)

    @property
    def stop_reason(self) -> str:
        return f"{self.generations_done} generations completed on {self.config.count} islands" if self.done else ""

    @property
    def next_batch_size(self) -> int:
        return sum(s.next_batch_size for s in self._statuses)

    def population_fitness(self) -> NDArray[np.float64]:
        """Every island's population fitness after the last tell (before migration), in island order."""
        return np.concatenate([s.fitness for s in self._statuses]) if self._statuses else np.zeros(0)

    def trace_extra(self) -> dict[str, float]:
        """Each island's population best and median (finite values; NaN when none), ``island_<i>_best`` and
        ``island_<i>_median``."""
        extra: dict[str, float] = {}
        for i, s in enumerate(self._statuses):
            finite = s.fitness[np.isfinite(s.fitness)]
            extra[f"island_{i}_best"] = float(np.max(selection_fitness(s.fitness)))
            extra[f"island_{i}_median"] = float(np.median(finite)) if finite.size else math.nan
        return extra

    # -- lifecycle ---------------------------------------------------------------------------------------------
    def setup(self, problem: Problem, *, seed: int) -> None:
        """Bind to ``problem`` (an :class:`IslandProblem`) and start island ``i`` from ``island_seeds(seed)[i]``."""
        pool = self._islands(problem).pool
        super().setup(problem, seed=seed)
        self._statuses = pool.call("start", [(s,) for s in island_seeds(seed, self.config.count)])

    def _setup(self) -> None:
        self.best_island, self.generations_done = None, -1

    def _ask(self) -> IslandBatch:
        return IslandBatch(self.pool.call("ask"))

    def _tell(self, candidates, fitness: NDArray[np.float64], grad) -> None:
        if not isinstance(candidates, IslandBatch):
            raise TypeError(f"{self.name}: tell: candidates: expected the IslandBatch of ask(), "
                            f"got {type(candidates).__name__}")
        pool, c = self.pool, self.config
        self._statuses = pool.call("tell", list(zip(candidates.parts, candidates.split(fitness), strict=True)))
        if self.last_improved_index is not None:
            self.best_island = candidates.island_of(self.last_improved_index)
        self.generations_done += 1
        if c.migrates_after(self.generations_done):
            outgoing = pool.call("emigrants", [(c.migrants,)] * c.count)
            pool.call("immigrate", [(outgoing[(i - 1) % c.count],) for i in range(c.count)])
            log.debug("generation %d: migrated %d individuals along the ring of %d islands",
                      self.generations_done, c.migrants, c.count)

    # -- checkpoints -------------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Settings, generation, best (with its island) and every island's GA state, in the layout island
        checkpoints have always had (so older run directories resume)."""
        if self._pending is not None:
            raise RuntimeError(f"{self.name}: state_dict: expected no pending ask (tell the batch first)")
        best = None
        if self.best_genome is not None:
            best = {"genome": self.problem.genome_to_json(self.best_genome), "fitness": self.best_fitness,
                    "island": self.best_island}
        return {"name": self.name, "best": best, **self._state_dict()}

    def load_state_dict(self, problem: Problem, state: Mapping[str, Any]) -> None:
        """Bind to ``problem`` and restore a :meth:`state_dict` into its islands; raises ``ValueError`` when
        ``state`` is malformed or was written with other settings."""
        if state.get("name") != self.name:
            raise ValueError(f"island state: name: expected {self.name!r}, got {state.get('name')!r}")
        self._islands(problem)
        self._check_genome_kind(problem)
        try:
            if IslandConfig(**state["config"]) != self.config:
                raise ValueError(f"island state: config: expected {asdict(self.config)}, got {state['config']}")
            best = state["best"]
            self.problem = problem
            self.best_genome = None if best is None else problem.genome_from_json(best["genome"])
            self.best_fitness = -math.inf if best is None else float(best["fitness"])
            self.best_island = None if best is None else int(best["island"])
            self._pending, self.last_improved_index = None, None
            self._load_state_dict(state)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"island state: malformed: {exc!r}") from exc

    def _state_dict(self) -> dict:
        return {"config": asdict(self.config), "generation": self.generations_done,
                "islands": self.pool.call("state_dict")}

    def _load_state_dict(self, state: Mapping[str, Any]) -> None:
        islands = list(state["islands"])
        if len(islands) != self.config.count:
            raise ValueError(f"island state: islands: expected {self.config.count}, got {len(islands)}")
        self.generations_done = int(state["generation"])
        self._statuses = self.pool.call("load_state_dict", [(s,) for s in islands])
