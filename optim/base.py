"""The optimizer protocol (batched ask/tell), seeding helpers, and the one run loop every optimizer shares.

An optimizer proposes a batch with :meth:`Optimizer.ask` — a list of genomes (the GA on structured
genomes) or a ``(batch, dimension)`` array (continuous optimizers, and the GA on vector genomes) — and
learns its fitness with :meth:`Optimizer.tell`. Fitness is "higher is better"; NaN fitness is treated
as ``-inf`` everywhere selection happens, so it is never best.

:func:`run` drives any optimizer on any :class:`~crawlies.optim.problem.Problem` under a rollout
budget and returns a frozen :class:`Result` with the full per-iteration trace. A run can be resumed
from a :class:`RunCheckpoint` taken by a callback, and then ends exactly as the uninterrupted run would.
"""

from __future__ import annotations

import contextlib
import enum
import gc
import logging
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar, cast

import numpy as np
from numpy.typing import NDArray

from crawlies.optim.problem import GENOME_KINDS

if TYPE_CHECKING:
    from crawlies.optim.problem import Problem

T = TypeVar("T")

log = logging.getLogger(__name__)

#: Bit generators an optimizer state may name (the default one; others would need their own checks).
_BIT_GENERATORS = {"PCG64": np.random.PCG64}


# -- seeding ---------------------------------------------------------------------------------------------
def make_rng(seed: int) -> np.random.Generator:
    """The one way crawlies turns a seed into a generator (PCG64), validating the seed."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    return np.random.Generator(np.random.PCG64(int(seed)))


def rng_state(rng: np.random.Generator) -> dict:
    """The generator's full state as a JSON-ready dict."""
    return dict(rng.bit_generator.state)


def rng_from_state(state: Mapping[str, Any]) -> np.random.Generator:
    """Inverse of :func:`rng_state`; raises ``ValueError`` for an unknown or malformed state."""
    name = state.get("bit_generator") if isinstance(state, Mapping) else None
    if name not in _BIT_GENERATORS:
        raise ValueError(f"rng state: bit_generator: expected one of {sorted(_BIT_GENERATORS)}, got {name!r}")
    bit_generator = _BIT_GENERATORS[name]()
    try:
        bit_generator.state = cast(Any, dict(state))  # each bit generator checks its own state layout
    except (TypeError, ValueError, KeyError) as exc:
        raise ValueError(f"rng state: malformed {name} state: {exc}") from exc
    return np.random.Generator(bit_generator)


def selection_fitness(fitness: NDArray[np.float64]) -> NDArray[np.float64]:
    """Fitness as selection sees it: NaN becomes ``-inf`` so it is never chosen as best."""
    f = np.asarray(fitness, dtype=np.float64)
    return np.where(np.isnan(f), -np.inf, f)


# -- the protocol -----------------------------------------------------------------------------------------
class Optimizer(ABC):
    """Base of every optimizer: batched ask/tell with protocol checks and best-so-far tracking.

    Subclasses implement :meth:`_setup`, :meth:`_ask`, :meth:`_tell`, :attr:`next_batch_size` and the
    ``_state`` pair; the base class validates the protocol (ask before tell, batch sizes), owns the one
    random generator, and keeps the best candidate ever told (NaN is never best).
    """

    #: Registry name, written into checkpoints.
    name: str = "optimizer"
    #: Genome kinds (:data:`crawlies.optim.problem.GENOME_KINDS`) it can optimize; ``setup`` and
    #: ``load_state_dict`` refuse a problem of another.
    genome_kinds: tuple[str, ...] = GENOME_KINDS

    def __init__(self) -> None:
        self._problem: Problem | None = None
        self._rng: np.random.Generator | None = None
        self.best_genome: Any = None
        self.best_fitness: float = -math.inf
        #: Index (within the last told batch) of a candidate that became the best so far, else None.
        self.last_improved_index: int | None = None
        self._pending: int | None = None
        self._last_fitness: NDArray[np.float64] = np.zeros(0)

    def _bound(self, value: T | None, what: str) -> T:
        """``value``, which the optimizer sets up; ``RuntimeError`` naming ``what`` while it is still None."""
        if value is None:
            raise RuntimeError(f"{self.name}: {what}: expected setup(problem, seed=...) or load_state_dict first")
        return value

    @property
    def problem(self) -> Problem:
        """The bound problem; ``RuntimeError`` before :meth:`setup` or :meth:`load_state_dict`."""
        return self._bound(self._problem, "problem")

    @problem.setter
    def problem(self, problem: Problem) -> None:
        self._problem = problem

    @property
    def rng(self) -> np.random.Generator:
        """The optimizer's one random generator; ``RuntimeError`` before it is set up."""
        return self._bound(self._rng, "rng")

    @rng.setter
    def rng(self, rng: np.random.Generator) -> None:
        self._rng = rng

    @property
    def is_bound(self) -> bool:
        """Whether :meth:`setup` or :meth:`load_state_dict` has bound a problem."""
        return self._problem is not None

    # -- lifecycle -----------------------------------------------------------------------------------
    def setup(self, problem: Problem, *, seed: int) -> None:
        """Bind to ``problem`` and start from scratch with a generator seeded by ``seed``."""
        self._check_genome_kind(problem)
        self.problem = problem
        self.rng = make_rng(seed)
        self.best_genome, self.best_fitness = None, -math.inf
        self.last_improved_index, self._pending = None, None
        self._setup()

    def ask(self) -> list | NDArray[np.float64]:
        """The next batch to evaluate: a list of genomes or a ``(batch, dimension)`` array."""
        if self._problem is None:
            raise RuntimeError(f"{self.name}: ask: expected setup(problem, seed=...) or load_state_dict first")
        if self._pending is not None:
            raise RuntimeError(f"{self.name}: ask: expected tell() for the pending batch of {self._pending} first")
        if self.done:
            raise RuntimeError(f"{self.name}: ask: the optimizer is done ({self.stop_reason})")
        batch = self._ask()
        self._pending = len(batch)
        return batch

    def tell(self, candidates: Sequence | NDArray[np.float64], fitness: NDArray[np.float64], grad=None) -> None:
        """Report the fitness of the batch from the last :meth:`ask`.

        Args:
            candidates: The asked batch (possibly refined, e.g. by a Lamarckian local search).
            fitness: Fitness per candidate, shape (batch,); higher is better, NaN is never best.
            grad: Optional fitness gradient per candidate, shape (batch, dimension) (vector genomes only).

        Raises:
            RuntimeError: no pending ask, or a batch of the wrong size or shape.
        """
        if self._pending is None:
            raise RuntimeError(f"{self.name}: tell: expected a batch from ask() first, got tell() without one")
        n = self._pending
        f = np.asarray(fitness, dtype=np.float64)
        if f.shape != (n,):
            raise RuntimeError(f"{self.name}: tell: fitness: expected shape ({n},) (the asked batch), got {f.shape}")
        if len(candidates) != n:
            raise RuntimeError(f"{self.name}: tell: candidates: expected {n} (the asked batch), got {len(candidates)}")
        if isinstance(candidates, np.ndarray) and candidates.ndim != 2:
            raise RuntimeError(
                f"{self.name}: tell: candidates: expected shape ({n}, dimension), got {candidates.shape}"
            )
        if grad is not None:
            g = np.asarray(grad, dtype=np.float64)
            expected = (n, np.shape(candidates)[1]) if isinstance(candidates, np.ndarray) else None
            if expected is None or g.shape != expected:
                raise RuntimeError(f"{self.name}: tell: grad: expected shape {expected}, got {g.shape}")
        self._update_best(candidates, f)
        self._pending = None
        self._last_fitness = f
        self._tell(candidates, f, grad)

    def _update_best(self, candidates, f: NDArray[np.float64]) -> None:
        sel = selection_fitness(f)
        self.last_improved_index = None
        if sel.size == 0:
            return
        k = int(np.argmax(sel))
        if sel[k] > self.best_fitness:
            genome = candidates[k]
            self.best_genome = np.array(genome, dtype=np.float64) if isinstance(candidates, np.ndarray) else genome
            self.best_fitness = float(sel[k])
            self.last_improved_index = k

    # -- what the run loop reads -----------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """Whether the optimizer has finished on its own (e.g. its generations are spent)."""
        return False

    @property
    def stop_reason(self) -> str:
        return ""

    @property
    @abstractmethod
    def next_batch_size(self) -> int:
        """Size of the batch the next :meth:`ask` returns (known without consuming randomness)."""

    @property
    def next_batch_rollouts(self) -> int:
        """Most rollouts the next ask/tell round may charge: its batch plus any backward passes the optimizer
        pulls from the problem while told (default: the batch alone). The run loop's budget check reads this."""
        return self.next_batch_size

    def population_fitness(self) -> NDArray[np.float64]:
        """Fitness the trace summarises each iteration (default: the last told batch)."""
        return self._last_fitness

    def trace_extra(self) -> Mapping[str, float]:
        """Further values of this iteration for :attr:`IterationRecord.extra` (default: none)."""
        return {}

    # -- checkpoints -----------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything needed to continue exactly: JSON-ready (genomes through the problem's codec)."""
        if self._problem is None or self._rng is None:
            raise RuntimeError(f"{self.name}: state_dict: expected setup() first")
        if self._pending is not None:
            raise RuntimeError(f"{self.name}: state_dict: expected no pending ask (tell the batch first)")
        best = None
        if self.best_genome is not None:
            best = {"genome": self.problem.genome_to_json(self.best_genome), "fitness": self.best_fitness}
        return {
            "name": self.name,
            "rng": rng_state(self.rng),
            "best": best,
            "last_fitness": self._last_fitness.tolist(),
            "state": self._state_dict(),
        }

    def load_state_dict(self, problem: Problem, state: Mapping[str, Any]) -> None:
        """Bind to ``problem`` and restore a :meth:`state_dict`; raises ``ValueError`` when malformed."""
        if state.get("name") != self.name:
            raise ValueError(f"optimizer state: name: expected {self.name!r}, got {state.get('name')!r}")
        self._check_genome_kind(problem)
        try:
            self.problem = problem
            self.rng = rng_from_state(state["rng"])
            best = state["best"]
            if best is None:
                self.best_genome, self.best_fitness = None, -math.inf
            else:
                self.best_genome = problem.genome_from_json(best["genome"])
                self.best_fitness = float(best["fitness"])
            self._last_fitness = np.asarray(state["last_fitness"], dtype=np.float64)
            self._pending, self.last_improved_index = None, None
            self._load_state_dict(state["state"])
        except (KeyError, TypeError, IndexError) as exc:
            raise ValueError(f"optimizer state ({self.name}): malformed: {exc!r}") from exc

    def _check_genome_kind(self, problem: Problem) -> None:
        if problem.genome_kind not in self.genome_kinds:
            expected = " or ".join(repr(k) for k in self.genome_kinds)
            raise ValueError(f"{self.name}: problem genome kind: expected {expected}, got {problem.genome_kind!r}")

    # -- subclass hooks --------------------------------------------------------------------------------
    @abstractmethod
    def _setup(self) -> None: ...

    @abstractmethod
    def _ask(self) -> list | NDArray[np.float64]: ...

    @abstractmethod
    def _tell(self, candidates, fitness: NDArray[np.float64], grad) -> None: ...

    @abstractmethod
    def _state_dict(self) -> dict: ...

    @abstractmethod
    def _load_state_dict(self, state: Mapping[str, Any]) -> None: ...


# -- the run loop -----------------------------------------------------------------------------------------
class Status(enum.Enum):
    """Why a run ended."""

    OPTIMIZER_DONE = "optimizer_done"  # e.g. the GA's generations are spent
    BUDGET_EXHAUSTED = "budget_exhausted"  # the next batch would exceed the rollout budget
    STOPPED_BY_CALLBACK = "stopped_by_callback"


@dataclass(frozen=True)
class IterationRecord:
    """One iteration of a run.

    Attributes:
        iteration: 0-based index (the GA's generation; 0 is the initial population).
        best: Best fitness so far (NaN never counts; ``-inf`` until a finite value is seen).
        median, mean, std: Over the optimizer's population this iteration (finite values only).
        rollouts: Rollouts spent so far (cumulative).
        wall_seconds: Wall time so far [s] (cumulative, across resumes).
        best_metrics: The problem's metrics of the best-so-far candidate (e.g. ``body_lengths``).
        extra: Further values of this iteration (:meth:`Optimizer.trace_extra`), one ``log.csv`` column each (the
            island model's per-island best and median); empty for a single optimizer.
    """

    iteration: int
    best: float
    median: float
    mean: float
    std: float
    rollouts: int
    wall_seconds: float
    best_metrics: Mapping[str, float] = field(default_factory=dict)
    extra: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["best_metrics"] = dict(self.best_metrics)
        del d["extra"]
        if self.extra:  # only then, so single-optimizer checkpoints stay as they were
            d["extra"] = dict(self.extra)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> IterationRecord:
        return cls(
            iteration=int(d["iteration"]),
            best=float(d["best"]),
            median=float(d["median"]),
            mean=float(d["mean"]),
            std=float(d["std"]),
            rollouts=int(d["rollouts"]),
            wall_seconds=float(d["wall_seconds"]),
            best_metrics={str(k): float(v) for k, v in d["best_metrics"].items()},
            extra={str(k): float(v) for k, v in d.get("extra", {}).items()},
        )


@dataclass(frozen=True)
class RunCheckpoint:
    """The run loop's state between iterations: enough to resume and end exactly as without the break."""

    trace: tuple[IterationRecord, ...]
    rollouts: int
    wall_seconds: float
    best_metrics: Mapping[str, float]
    optimizer_state: Mapping[str, Any]

    @property
    def iteration(self) -> int:
        """Index of the last completed iteration (-1 if none)."""
        return len(self.trace) - 1

    def to_dict(self, *, trace: bool = True) -> dict:
        """JSON-ready; ``trace=False`` leaves the trace out (a run directory keeps it in ``trace.jsonl``)."""
        out: dict[str, Any] = {"trace": [r.to_dict() for r in self.trace]} if trace else {}
        return out | {
            "rollouts": self.rollouts,
            "wall_seconds": self.wall_seconds,
            "best_metrics": dict(self.best_metrics),
            "optimizer": dict(self.optimizer_state),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RunCheckpoint:
        """Raises ``ValueError`` when malformed."""
        try:
            return cls(
                trace=tuple(IterationRecord.from_dict(r) for r in d["trace"]),
                rollouts=int(d["rollouts"]),
                wall_seconds=float(d["wall_seconds"]),
                best_metrics={str(k): float(v) for k, v in d["best_metrics"].items()},
                optimizer_state=dict(d["optimizer"]),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValueError(f"run checkpoint: malformed: {exc!r}") from exc


@dataclass(frozen=True)
class Result:
    """What :func:`run` returns.

    Attributes:
        status: Why the run ended.
        message: The same for humans.
        best_genome: Best candidate ever told (``None`` if every fitness was NaN).
        best_fitness: Its fitness (``-inf`` if none).
        best_metrics: The problem's metrics of the best candidate.
        trace: One record per iteration, including those before a resume.
        rollouts: Rollouts spent in total.
        wall_seconds: Wall time in total [s].
    """

    status: Status
    message: str
    best_genome: Any
    best_fitness: float
    best_metrics: Mapping[str, float]
    trace: tuple[IterationRecord, ...]
    rollouts: int
    wall_seconds: float


@dataclass
class Progress:
    """What a callback sees after each iteration (read it; don't keep it)."""

    record: IterationRecord
    problem: Problem
    optimizer: Optimizer
    trace: tuple[IterationRecord, ...]
    best_metrics: Mapping[str, float]

    def checkpoint(self) -> RunCheckpoint:
        """A checkpoint of the run as of this iteration."""
        return RunCheckpoint(
            trace=self.trace,
            rollouts=self.record.rollouts,
            wall_seconds=self.record.wall_seconds,
            best_metrics=dict(self.best_metrics),
            optimizer_state=self.optimizer.state_dict(),
        )


#: A callback returns a truthy value to stop the run.
Callback = Callable[[Progress], "bool | None"]


def _record(iteration: int, optimizer: Optimizer, rollouts: int, wall_seconds: float, best_metrics) -> IterationRecord:
    """The trace entry of one iteration; population statistics over finite fitness only."""
    f = np.asarray(optimizer.population_fitness(), dtype=np.float64)
    f = f[np.isfinite(f)]
    median, mean, std = (float(np.median(f)), float(f.mean()), float(f.std())) if f.size else (math.nan,) * 3
    return IterationRecord(
        iteration=iteration,
        best=optimizer.best_fitness,
        median=median,
        mean=mean,
        std=std,
        rollouts=rollouts,
        wall_seconds=wall_seconds,
        best_metrics=dict(best_metrics),
        extra=dict(optimizer.trace_extra()),
    )


#: Iterations between full collections while :func:`collect_between_iterations` holds the cyclic collector.
FULL_COLLECTION_EVERY = 100


@contextlib.contextmanager
def collect_between_iterations():
    """Hold Python's automatic cyclic garbage collector during a run loop and collect at iteration ends.

    Breeding a large population allocates enough long-lived objects to set off the automatic collector's
    full passes over every live object again and again: holding it made a 4,096-genome GA generation's host
    work faster in 7 of 8 A/Bs on a 2-core CPU, by 10–17 % in 6 (benchmarks/sim-cpu.md). Almost nothing a run
    allocates forms reference cycles,
    so reference counting frees it at once; the yielded ``after_iteration(i)`` collects the young
    generations (whatever cyclic garbage this iteration left) and every :data:`FULL_COLLECTION_EVERY`
    iterations everything. The collector's previous state is restored on exit, exception or not; a
    collector the caller had disabled stays off and is not run."""
    was_enabled = gc.isenabled()
    gc.disable()

    def after_iteration(iteration: int) -> None:
        if was_enabled:
            gc.collect(2 if (iteration + 1) % FULL_COLLECTION_EVERY == 0 else 1)

    try:
        yield after_iteration
    finally:
        if was_enabled:
            gc.enable()


def run(
    problem: Problem,
    optimizer: Optimizer,
    *,
    budget_rollouts: int | None = None,
    seed: int | None = None,
    callbacks: Sequence[Callback] = (),
    resume: RunCheckpoint | None = None,
) -> Result:
    """Drive ``optimizer`` on ``problem`` until it is done, the budget is spent, or a callback stops it.

    Args:
        problem: What to optimize.
        optimizer: A fresh optimizer (set up here from ``seed``, or restored from ``resume``).
        budget_rollouts: Most rollouts to spend; the run stops before a batch that could exceed it, backward
            passes included (:attr:`Optimizer.next_batch_rollouts`; ``None``: no limit, so the optimizer must end
            on its own).
        seed: Seeds the optimizer's generator (required unless resuming).
        callbacks: Called after every iteration with a :class:`Progress`; a truthy return stops the run.
        resume: Continue from this checkpoint instead of starting afresh.
    """
    if budget_rollouts is not None and (isinstance(budget_rollouts, bool) or budget_rollouts < 1):
        raise ValueError(f"budget_rollouts: expected an integer >= 1 or None, got {budget_rollouts!r}")
    if resume is None:
        if seed is None:
            raise ValueError("seed: expected an integer >= 0 for a fresh run, got None")
        optimizer.setup(problem, seed=seed)
        trace: list[IterationRecord] = []
        base_rollouts, base_wall, best_metrics = 0, 0.0, {}
    else:
        optimizer.load_state_dict(problem, resume.optimizer_state)
        trace = list(resume.trace)
        base_rollouts, base_wall, best_metrics = resume.rollouts, resume.wall_seconds, dict(resume.best_metrics)
        log.info("resuming after iteration %d (%d rollouts)", resume.iteration, resume.rollouts)
    start, start_rollouts = time.perf_counter(), problem.rollouts
    with collect_between_iterations() as after_iteration:
        while True:
            rollouts = base_rollouts + problem.rollouts - start_rollouts
            if optimizer.done:
                status, message = Status.OPTIMIZER_DONE, optimizer.stop_reason
                break
            cost = optimizer.next_batch_rollouts
            if budget_rollouts is not None and rollouts + cost > budget_rollouts:
                status = Status.BUDGET_EXHAUSTED
                message = f"{rollouts} of {budget_rollouts} rollouts spent; the next batch may need {cost}"
                break
            candidates = optimizer.ask()
            fitness = problem.evaluate(candidates)
            optimizer.tell(candidates, fitness)
            if optimizer.last_improved_index is not None:
                best_metrics = problem.metrics_of(optimizer.last_improved_index)
            rollouts = base_rollouts + problem.rollouts - start_rollouts
            record = _record(len(trace), optimizer, rollouts, base_wall + time.perf_counter() - start, best_metrics)
            trace.append(record)
            log.debug("iteration %d: best %.6g, median %.6g", record.iteration, record.best, record.median)
            progress = Progress(record, problem, optimizer, tuple(trace), dict(best_metrics))
            stop = any([bool(cb(progress)) for cb in callbacks])
            after_iteration(record.iteration)
            if stop:
                status = Status.STOPPED_BY_CALLBACK
                message = f"stopped by a callback after iteration {record.iteration}"
                break
    return Result(
        status=status,
        message=message,
        best_genome=optimizer.best_genome,
        best_fitness=optimizer.best_fitness,
        best_metrics=dict(best_metrics),
        trace=tuple(trace),
        rollouts=base_rollouts + problem.rollouts - start_rollouts,
        wall_seconds=base_wall + time.perf_counter() - start,
    )
