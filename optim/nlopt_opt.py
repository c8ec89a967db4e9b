"""NLopt's bound-constrained algorithms behind the batched ask/tell protocol: several instances in lockstep.

NLopt calls its objective with one point at a time and keeps control until it is done. To serve a whole
device batch per round, ``population`` NLopt instances (multi-start) each run ``optimize`` in their own
Python thread; an instance's objective callback posts its point and blocks until the point is scored.
:meth:`ask` gathers the one pending point of every live instance (in instance order), :meth:`tell`
hands each instance its value and waits until it has posted its next point or finished, one instance
after the other. So only one NLopt instance ever computes at a time: the threads add no
nondeterminism (NLopt's random generator, used by the stochastic algorithms, is seeded per start
inside its thread), and a fixed seed gives the same trace.

Each instance ends on its own stopping rule (``xtol_rel``, ``ftol_rel``, ``maxeval``) or on an NLopt
exception (``RoundoffLimited``, ``ForcedStop``, ``nlopt.runtime_error`` — which is not a
``RuntimeError`` — or an invalid argument); nothing is lost, since every point NLopt asks for passes
through :meth:`tell`, where the protocol keeps the best. With ``restart`` (the default) the ended
instance's slot starts a fresh instance from a new uniform random point, so the batch stays full.
Algorithms that ignore the starting point (the deterministic DIRECT family) get a sub-box each instead:
the first ``population`` starts tile the box, split along coordinates the seed picks; later ones take
random sub-boxes of the same size.

A non-finite fitness is never passed to NLopt (NaN would silently burn its whole budget): it is told a
penalty just below the worst finite fitness seen so far. Gradient algorithms (``LD_*``) need a problem
with gradients (``has_gradient``, :mod:`crawlies.optim.parameter_problem`): the gradient comes with
``tell(x, f, grad=...)``, or, when the caller passes none, from ``problem.gradient(x)`` (the backward
passes, which the problem counts as rollouts). ``lockstep=False`` is the sequential fallback: one instance at a time,
batches of one point.

Checkpoints replay the told values through fresh NLopt instances (:mod:`crawlies.optim.tell_log`).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import weakref
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from crawlies.optim.base import Optimizer, rng_from_state, rng_state
from crawlies.optim.tell_log import TellLog, check_replay

log = logging.getLogger(__name__)

#: Supported algorithms (all take bound constraints). LN: local derivative-free; GN: global
#: derivative-free; LD: local, gradient-based.
LOCAL_ALGORITHMS = ("LN_BOBYQA", "LN_COBYLA", "LN_NELDERMEAD", "LN_NEWUOA_BOUND", "LN_SBPLX")
GLOBAL_ALGORITHMS = ("GN_CRS2_LM", "GN_DIRECT", "GN_DIRECT_L", "GN_DIRECT_L_RAND", "GN_ESCH", "GN_ISRES")
GRADIENT_ALGORITHMS = ("LD_CCSAQ", "LD_LBFGS", "LD_MMA", "LD_SLSQP", "LD_TNEWTON_PRECOND_RESTART", "LD_VAR2")
ALGORITHMS = LOCAL_ALGORITHMS + GLOBAL_ALGORITHMS + GRADIENT_ALGORITHMS
#: Algorithms that ignore the starting point: multi-starts differ by their sub-box instead.
BOX_STARTED = ("GN_DIRECT", "GN_DIRECT_L", "GN_DIRECT_L_RAND")
#: Registry prefix: ``make_optimizer("nlopt:LN_BOBYQA")``.
PREFIX = "nlopt:"
#: Upper bound of the seeds drawn for ``nlopt.srand``.
_SEED_LIMIT = 2**31 - 1
#: Penalty (fitness) for a non-finite value before any finite fitness has been seen.
_FIRST_PENALTY = -1.0e6


def _import_nlopt():
    try:
        import nlopt
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise ImportError("the nlopt optimizers need the nlopt package: pip install 'nlopt>=2.9'") from exc
    return nlopt


@dataclass(frozen=True)
class NLoptConfig:
    """Hyperparameters of :class:`NLoptOptimizer`.

    Attributes:
        algorithm: One of :data:`ALGORITHMS`; ``None``: taken from the registry name (``nlopt:<ALGORITHM>``).
        population: NLopt instances run in lockstep, i.e. the batch size (with ``lockstep=False``:
            instances run one after another, and without ``restart`` this many start in all).
        generations: Rounds after the first (``generations + 1`` batches in all, as for the GA).
        maxeval: Evaluations per instance before it ends (0: no limit; it ends on its tolerances).
        xtol_rel, ftol_rel: NLopt's relative tolerances on the point and the objective, per instance.
        initial_step: Local derivative-free algorithms: first step as a fraction of the box width.
        nlopt_population: CRS2/ISRES/ESCH population (0: NLopt's default).
        restart: Start a fresh instance from a new random point when one ends (keeps the batch full).
        lockstep: ``True``: ``population`` instances per batch; ``False``: sequential, one point per batch.
    """

    algorithm: str | None = None
    population: int = 8
    generations: int = 1000
    maxeval: int = 0
    xtol_rel: float = 1e-6
    ftol_rel: float = 1e-8
    initial_step: float = 0.1
    nlopt_population: int = 0
    restart: bool = True
    lockstep: bool = True

    def __post_init__(self) -> None:
        def fail(name: str, expected: str) -> None:
            raise ValueError(f"NLoptConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

        def integer(name: str, low: int) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                fail(name, f"an integer >= {low}")

        if self.algorithm is not None and self.algorithm not in ALGORITHMS:
            fail("algorithm", f"one of {ALGORITHMS}")
        integer("population", 1)
        integer("generations", 0)
        integer("maxeval", 0)
        integer("nlopt_population", 0)
        for name in ("xtol_rel", "ftol_rel"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                fail(name, "a tolerance >= 0")
        step = self.initial_step
        if isinstance(step, bool) or not isinstance(step, (int, float)) or not 0 < step <= 1:
            fail("initial_step", "a fraction of the box width in (0, 1]")
        for name in ("restart", "lockstep"):
            if not isinstance(getattr(self, name), bool):
                fail(name, "true or false")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


def registry_entries() -> dict[str, tuple[type, Any]]:
    """``OPTIMIZERS`` entries ``nlopt:<ALGORITHM> -> (NLoptConfig, factory)`` for every supported algorithm."""
    return {PREFIX + a: (NLoptConfig, _Factory(a)) for a in ALGORITHMS}


class _Factory:
    """Builds the optimizer of one algorithm from an :class:`NLoptConfig` (or ``None``), as ``make_optimizer`` does."""

    @property
    def genome_kinds(self) -> tuple[str, ...]:
        """:class:`NLoptOptimizer`'s, for callers that check the registry entry."""
        return NLoptOptimizer.genome_kinds

    def __init__(self, algorithm: str) -> None:
        self.algorithm = algorithm

    def __call__(self, config: NLoptConfig | None = None) -> NLoptOptimizer:
        return NLoptOptimizer(config, algorithm=self.algorithm)

    def __repr__(self) -> str:
        return f"NLoptOptimizer[{self.algorithm}]"


# -- one NLopt instance in its thread -------------------------------------------------------------------------
@dataclass(frozen=True)
class _Start:
    """Everything one NLopt instance starts from (plain data: the thread must not hold the optimizer)."""

    number: int
    algorithm: str
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    x0: NDArray[np.float64]
    seed: int
    config: NLoptConfig


@dataclass(frozen=True)
class Outcome:
    """How one NLopt instance ended.

    Attributes:
        start: Start number (0-based, in start order).
        evaluations: Points it was told.
        reason: NLopt's result name (``XTOL_REACHED``, ``MAXEVAL_REACHED``, ...) or the exception's
            (``RoundoffLimited``, ``ForcedStop``, ``runtime_error: ...``).
        best_fitness: Best fitness among its points (``-inf`` if none was finite).
    """

    start: int
    evaluations: int
    reason: str
    best_fitness: float


_RESULT_NAMES = ("SUCCESS", "STOPVAL_REACHED", "FTOL_REACHED", "XTOL_REACHED", "MAXEVAL_REACHED", "MAXTIME_REACHED")


def _drive(start: _Start, inbox: queue.SimpleQueue, outbox: queue.SimpleQueue) -> None:
    """Thread body: run NLopt from ``start``; post ("point", x) per evaluation and ("end", reason) once."""
    nlopt = _import_nlopt()
    reason = "not started"
    try:
        nlopt.srand(start.seed)  # NLopt's generator is per thread; seeded here, it is deterministic
        opt = nlopt.opt(getattr(nlopt, start.algorithm), len(start.x0))
        opt.set_lower_bounds(start.lower)
        opt.set_upper_bounds(start.upper)
        c = start.config
        opt.set_xtol_rel(c.xtol_rel)
        opt.set_ftol_rel(c.ftol_rel)
        if c.maxeval:
            opt.set_maxeval(c.maxeval)
        if start.algorithm.startswith("LN_"):
            opt.set_initial_step(c.initial_step * (start.upper - start.lower))
        if c.nlopt_population and start.algorithm in ("GN_CRS2_LM", "GN_ISRES", "GN_ESCH"):
            opt.set_population(c.nlopt_population)

        last = [0.0]

        def objective(x, grad):
            if opt.get_force_stop():
                return last[0]
            outbox.put(("point", np.array(x, dtype=np.float64)))
            reply = inbox.get()
            if reply is None:
                # Stop by flag with a finite value: raising here makes NLopt continue on HUGE_VAL, and
                # some algorithms (NEWUOA) then spin for minutes, holding the GIL.
                opt.force_stop()
                return last[0]
            last[0], gradient = reply
            if grad.size > 0:
                grad[:] = gradient
            return last[0]

        opt.set_max_objective(objective)
        opt.optimize(start.x0)
        code = opt.last_optimize_result()
        reason = _RESULT_NAMES[code - 1] if 1 <= code <= len(_RESULT_NAMES) else f"result {code}"
    except nlopt.RoundoffLimited:
        reason = "RoundoffLimited"
    except nlopt.ForcedStop:
        reason = "ForcedStop"
    except nlopt.runtime_error as exc:  # NLopt's generic failure; not a subclass of RuntimeError
        reason = f"runtime_error: {exc}"
    except Exception as exc:  # an invalid argument or a bug must reach the main thread, not hang it
        reason = f"{type(exc).__name__}: {exc}"
    finally:
        outbox.put(("end", reason))


class _Instance:
    """The main thread's handle on one NLopt instance: its pending point, or how it ended."""

    def __init__(self, start: _Start) -> None:
        self.start = start
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.outbox: queue.SimpleQueue = queue.SimpleQueue()
        self.point: NDArray[np.float64] | None = None
        self.reason: str | None = None
        self.evaluations = 0
        self.best_fitness = -math.inf
        self.thread = threading.Thread(
            target=_drive, args=(start, self.inbox, self.outbox), name=f"nlopt-{start.number}", daemon=True
        )
        self.thread.start()
        self._wait()

    @property
    def live(self) -> bool:
        return self.point is not None

    def _wait(self) -> None:
        kind, payload = self.outbox.get()
        if kind == "point":
            self.point = payload
        else:
            self.point, self.reason = None, payload
            self.thread.join()

    def reply(self, value: float, gradient: NDArray[np.float64], fitness: float) -> None:
        """Answer the pending point and wait until the instance asks again or ends."""
        self.evaluations += 1
        if fitness > self.best_fitness:
            self.best_fitness = fitness
        self.inbox.put((value, gradient))
        self._wait()

    def outcome(self) -> Outcome:
        return Outcome(self.start.number, self.evaluations, self.reason or "", self.best_fitness)


def _signal_stop(instances: list[_Instance | None]) -> None:
    """Wake every waiting instance with a stop (its callback raises ForcedStop); never blocks, so it is
    safe from a finaliser running on any thread."""
    for inst in instances:
        if inst is not None and inst.live:
            inst.inbox.put(None)
            inst.point = None


# -- the optimizer -----------------------------------------------------------------------------------------------
class NLoptOptimizer(Optimizer):
    """One NLopt algorithm, multi-started: ``ask`` returns one point per live instance, a (batch, dimension) array.

    Args:
        config: Hyperparameters (``None``: defaults).
        algorithm: The NLopt algorithm (overrides ``config.algorithm``, which must then be ``None`` or equal).
    """

    genome_kinds = ("vector",)

    def __init__(self, config: NLoptConfig | None = None, *, algorithm: str | None = None) -> None:
        super().__init__()
        config = config or NLoptConfig()
        if algorithm is not None and config.algorithm not in (None, algorithm):
            raise ValueError(
                f"nlopt: config.algorithm: expected {algorithm!r} (the registry name), got {config.algorithm!r}"
            )
        algorithm = algorithm or config.algorithm or "LN_BOBYQA"
        if algorithm not in ALGORITHMS:
            raise ValueError(f"nlopt: algorithm: expected one of {ALGORITHMS}, got {algorithm!r}")
        self.config = config
        self.algorithm = algorithm
        self.name = PREFIX + algorithm
        self.generation = 0  # rounds told
        self.outcomes: list[Outcome] = []
        self._slots: list[_Instance | None] = []
        self._starts = 0
        self._seen_worst = math.inf
        self._split_order: NDArray[np.int64] | None = None
        self._asked: NDArray[np.float64] | None = None
        self._log: TellLog | None = None
        self._finalizer = weakref.finalize(self, _signal_stop, self._slots)

    @property
    def needs_gradient(self) -> bool:
        """Whether ``tell`` needs the fitness gradient (``LD_*`` algorithms)."""
        return self.algorithm.startswith("LD_")

    # -- protocol ----------------------------------------------------------------------------------------------
    @property
    def next_batch_size(self) -> int:
        return sum(1 for inst in self._slots if inst is not None and inst.live)

    @property
    def next_batch_rollouts(self) -> int:
        """Rollouts the next batch costs: a forward pass per point, and a backward pass for ``LD_*``."""
        return self.next_batch_size * (2 if self.needs_gradient else 1)

    @property
    def done(self) -> bool:
        return self.generation > self.config.generations or self.next_batch_size == 0

    @property
    def stop_reason(self) -> str:
        if not self.done:
            return ""
        if self.generation > self.config.generations:
            return f"{self.config.generations + 1} rounds completed"
        reasons = sorted({o.reason for o in self.outcomes})
        return f"every NLopt instance ended ({'; '.join(reasons)})"

    def tell(self, candidates, fitness, grad=None) -> None:
        """As :meth:`Optimizer.tell`; the candidates must be the asked points (NLopt asked for those), and
        gradient algorithms need ``grad``."""
        n = self._pending
        if n is not None and np.shape(fitness) == (n,) and len(candidates) == n:  # else the base names the misuse
            x = np.asarray(candidates, dtype=np.float64)
            asked = self._bound(self._asked, "asked batch")
            if x.shape == asked.shape and not np.array_equal(x, asked):
                raise RuntimeError(f"{self.name}: tell: candidates: expected the asked points, got other points")
            if self.needs_gradient and grad is None:
                gradient = getattr(self.problem, "gradient", None)
                if not callable(gradient):
                    raise RuntimeError(
                        f"{self.name}: tell: grad: expected the fitness gradient, shape ({n}, "
                        f"{self.problem.dimension}), or a problem with gradient(x); got neither"
                    )
                grad = gradient(x)  # the backward passes, counted as rollouts by the problem
        super().tell(candidates, fitness, grad)

    def close(self) -> None:
        """End every NLopt thread now (they also end when the optimizer is garbage collected)."""
        waiting = [inst for inst in self._slots if inst is not None and inst.live]
        _signal_stop(self._slots)
        for inst in waiting:
            inst.thread.join()

    def _setup(self) -> None:
        if self.needs_gradient and not getattr(self.problem, "has_gradient", False):
            raise ValueError(
                f"{self.name}: problem: expected one with gradients (has_gradient, e.g. CpgParameterProblem), "
                f"got {type(self.problem).__name__} without"
            )
        self.close()
        self._log = TellLog(rng_state(self.rng))
        self.generation, self._starts, self._seen_worst, self._asked = 0, 0, math.inf, None
        self.outcomes = []
        # the coordinates a box-started algorithm's tiling splits, in split order
        self._split_order = self.rng.permutation(self.problem.dimension) if self.algorithm in BOX_STARTED else None
        slot_count = self.config.population if self.config.lockstep else 1
        self._slots[:] = [None] * slot_count
        for k in range(slot_count):
            self._fill(k)

    def _fill(self, slot: int) -> None:
        """Start a new instance in ``slot`` if starts remain; keep starting while they end without a point."""
        limit = math.inf if self.config.restart else self.config.population
        while self._starts < limit:
            inst = _Instance(self._next_start())
            self._slots[slot] = inst
            if inst.live:
                return
            self.outcomes.append(inst.outcome())
            log.warning("%s: start %d ended before its first evaluation: %s", self.name, inst.start.number, inst.reason)
            if self.config.restart:
                break  # it would fail again: leave the slot empty rather than loop
        self._slots[slot] = None

    def _next_start(self) -> _Start:
        p, number = self.problem, self._starts
        self._starts += 1
        width = p.upper - p.lower
        if self.algorithm in BOX_STARTED:
            low, high = _sub_box(number, self.config.population, self._bound(self._split_order, "split order"),
                                 self.rng)
            lower, upper = p.lower + low * width, p.lower + high * width
            x0 = 0.5 * (lower + upper)
        else:
            lower, upper = p.lower.copy(), p.upper.copy()
            x0 = p.lower + self.rng.random(p.dimension) * width
        seed = int(self.rng.integers(_SEED_LIMIT))
        return _Start(number, self.algorithm, lower, upper, np.clip(x0, lower, upper), seed, self.config)

    def _ask(self) -> NDArray[np.float64]:
        points = [self._bound(inst.point, "instance point") for inst in self._slots if inst is not None and inst.live]
        self._asked = np.clip(np.stack(points), self.problem.lower, self.problem.upper)
        return self._asked.copy()

    def _tell(self, candidates, fitness: NDArray[np.float64], grad) -> None:
        self._bound(self._log, "tell log").record(self._bound(self._asked, "asked batch"), candidates, fitness, grad)
        finite = fitness[np.isfinite(fitness)]
        if finite.size:
            self._seen_worst = min(self._seen_worst, float(finite.min()))
        penalty = _FIRST_PENALTY if math.isinf(self._seen_worst) else self._seen_worst - 1.0 - abs(self._seen_worst)
        live = [k for k, inst in enumerate(self._slots) if inst is not None and inst.live]
        for row, k in enumerate(live):
            f = float(fitness[row])
            ok = math.isfinite(f)
            g = np.zeros(self.problem.dimension) if grad is None or not ok else np.nan_to_num(
                np.asarray(grad[row], dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0
            )
            inst = self._bound(self._slots[k], "instance")
            inst.reply(f if ok else penalty, g, f if ok else -math.inf)
            if not inst.live:
                self.outcomes.append(inst.outcome())
                log.debug("%s: start %d ended: %s", self.name, inst.start.number, inst.reason)
                self._fill(k)
        self.generation += 1

    # -- checkpoints -----------------------------------------------------------------------------------------
    def _state_dict(self) -> dict:
        return {"log": self._bound(self._log, "tell log").to_dict()}

    def _load_state_dict(self, state: Mapping[str, Any]) -> None:
        initial, batches, digest = TellLog.batches_from_dict(state["log"])
        saved_rng = self.rng.bit_generator.state
        self.rng = rng_from_state(initial)
        self._setup()
        for batch in batches:
            if self.next_batch_size == 0 or batch.fitness.shape != (self.next_batch_size,):
                raise ValueError(
                    f"optimizer state ({self.name}): round {self.generation}: expected {self.next_batch_size} "
                    f"fitness values, got {batch.fitness.shape}"
                )
            asked = self._ask()
            self._tell(asked if batch.candidates is None else batch.candidates, batch.fitness, batch.grad)
        check_replay(self.name, self._bound(self._log, "tell log"), digest, self.rng, saved_rng)


def _sub_box(number: int, count: int, split_order: NDArray[np.int64], rng: np.random.Generator):
    """Unit-cube sub-box (low, high) of start ``number``: the first ``count`` tile the cube (each prime
    factor of ``count`` splits the next coordinate of ``split_order``), later ones are random boxes of the
    same size."""
    dimension = len(split_order)
    splits = np.ones(dimension, dtype=np.int64)
    for k, p in enumerate(_prime_factors(count)):
        splits[split_order[k % dimension]] *= p
    width = 1.0 / splits
    if number < count:
        index = np.array(np.unravel_index(number, tuple(splits)), dtype=np.float64)
        low = index * width
    else:
        low = rng.random(dimension) * (1.0 - width)
    return low, np.minimum(low + width, 1.0)


def _prime_factors(n: int) -> list[int]:
    factors, p = [], 2
    while n > 1:
        while n % p == 0:
            factors.append(p)
            n //= p
        p += 1
    return factors
