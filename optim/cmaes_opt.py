"""CMA-ES through the maintained ``cmaes`` package (CyberAgentAILab), behind the batched ask/tell protocol.

The search runs in the problem's box rescaled to the unit cube, so one step size fits every coordinate;
``cmaes`` keeps samples inside by resampling (then clipping). Fitness is maximised, ``cmaes`` minimises:
it is told ``-fitness``, with NaN and infinite values replaced by a value just worse than the batch's
worst finite one, so they rank last without wrecking the step-size statistics.

With ``restart="ipop"`` a converged search (``cmaes``'s own ``should_stop``: flat fitness history,
vanishing or diverging step, degenerate covariance) restarts from a new random mean with the population
multiplied by ``population_growth`` (IPOP-CMA-ES, Auger & Hansen 2005). ``cmaes``'s test only fires once the
whole recent history is flat to 1e-12, which a search stuck on a rough plateau of a rollout objective never
is; ``stagnation`` adds the test of a stalled search: the search's best fitness has not risen by more than
``stagnation_tolerance`` in that many generations (Hansen's *TolStagnation* in spirit, on the best rather than
the median). Default population and step-size
rules are the package's, after Hansen (2016), "The CMA Evolution Strategy: A Tutorial", eq. 48.

Checkpoints replay the told fitness through a fresh ``cmaes.CMA`` (see :mod:`crawlies.optim.tell_log`),
so they need none of the package's private state.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from crawlies.optim.base import Optimizer, rng_from_state, rng_state
from crawlies.optim.tell_log import TellLog, check_replay

RESTARTS = ("none", "ipop")
INITIAL_MEANS = ("random", "center")
#: Upper bound of the seeds drawn for ``cmaes.CMA`` (NumPy's RandomState takes 32-bit seeds).
_SEED_LIMIT = 2**31 - 1


def _import_cmaes():
    try:
        import cmaes
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise ImportError("the cmaes optimizer needs the cmaes package: pip install 'cmaes>=0.11'") from exc
    return cmaes


@dataclass(frozen=True)
class CMAESConfig:
    """Hyperparameters of :class:`CMAES`.

    Attributes:
        population: Samples per generation λ; ``None``: the package's default 4 + ⌊3 ln D⌋.
        generations: Generations after the first (``generations + 1`` batches in all, as for the GA).
        sigma: Initial step size as a fraction of the box width (the search runs in the unit cube).
        initial_mean: ``"random"`` (uniform in the box, from the optimizer's seed) or ``"center"``.
        restart: ``"ipop"`` (restart a converged search with a larger population) or ``"none"`` (stop).
        population_growth: IPOP's population factor per restart (> 1).
        max_resampling: Draws per sample before an out-of-box one is clipped (``cmaes``'s ``n_max_resampling``).
        lr_adapt: Learning-rate adaptation (Nomura et al. 2023), for noisy or multimodal problems.
        stagnation: Generations without progress after which a search counts as converged (0: only ``cmaes``'s
            own test). Progress is a rise of the search's best fitness by more than ``stagnation_tolerance``.
        stagnation_tolerance: The smallest rise of the best fitness that counts as progress [fitness units].
    """

    #: Fields written to a run's config only away from these values, so that configs written before the
    #: fields existed read and write back byte for byte (their digests are what their checkpoints hold).
    LEGACY_VALUES: ClassVar[dict[str, float]] = {"stagnation": 0, "stagnation_tolerance": 0.01}

    population: int | None = None
    generations: int = 100
    sigma: float = 0.25
    initial_mean: str = "random"
    restart: str = "ipop"
    population_growth: float = 2.0
    max_resampling: int = 100
    lr_adapt: bool = False
    stagnation: int = 0
    stagnation_tolerance: float = 0.01

    def __post_init__(self) -> None:
        def fail(name: str, expected: str) -> None:
            raise ValueError(f"CMAESConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

        def integer(name: str, low: int) -> bool:
            v = getattr(self, name)
            return bool(not isinstance(v, bool) and isinstance(v, (int, np.integer)) and v >= low)

        if self.population is not None and not integer("population", 2):
            fail("population", "an integer >= 2 or None (automatic)")
        if not integer("generations", 0):
            fail("generations", "an integer >= 0")
        if not integer("max_resampling", 1):
            fail("max_resampling", "an integer >= 1")
        if not integer("stagnation", 0):
            fail("stagnation", "an integer >= 0 (0: off)")
        tol = self.stagnation_tolerance
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not math.isfinite(tol) or tol < 0:
            fail("stagnation_tolerance", "a number >= 0")
        if isinstance(self.sigma, bool) or not isinstance(self.sigma, (int, float)) or not 0 < self.sigma <= 1:
            fail("sigma", "a fraction of the box width in (0, 1]")
        if self.initial_mean not in INITIAL_MEANS:
            fail("initial_mean", f"one of {INITIAL_MEANS}")
        if self.restart not in RESTARTS:
            fail("restart", f"one of {RESTARTS}")
        growth = self.population_growth
        if isinstance(growth, bool) or not isinstance(growth, (int, float)) or not math.isfinite(growth) or growth <= 1:
            fail("population_growth", "a number > 1")
        if not isinstance(self.lr_adapt, bool):
            fail("lr_adapt", "true or false")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


def minimisation_values(fitness: NDArray[np.float64]) -> NDArray[np.float64]:
    """``-fitness`` with non-finite entries just worse (larger) than the worst finite one (0 if none)."""
    v = -np.asarray(fitness, dtype=np.float64)
    finite = np.isfinite(v)
    if finite.all():
        return v
    worst = float(v[finite].max()) if finite.any() else 0.0
    return np.where(finite, v, worst + 1.0 + abs(worst))


class CMAES(Optimizer):
    """CMA-ES (``cmaes.CMA``) on vector genomes, batched: ``ask`` returns a (λ, dimension) array in the box."""

    name = "cmaes"
    genome_kinds = ("vector",)

    def __init__(self, config: CMAESConfig | None = None) -> None:
        super().__init__()
        self.config = config or CMAESConfig()
        self._cma: Any = None  # cmaes.CMA (the package has no type hints)
        self.generation = 0  # batches told
        self.restarts = 0
        self._asked: NDArray[np.float64] | None = None
        self._log: TellLog | None = None
        self._converged = False
        self._search_best = -math.inf  # the current search's best fitness, and the generation it rose last
        self._search_progress = 0

    # -- protocol ----------------------------------------------------------------------------------------------
    @property
    def next_batch_size(self) -> int:
        return int(self._cma.population_size)

    @property
    def done(self) -> bool:
        return self.generation > self.config.generations or self._converged

    @property
    def stop_reason(self) -> str:
        if self._converged:
            return f"CMA-ES converged after {self.generation} generations (restart = 'none')"
        return f"{self.config.generations + 1} generations completed" if self.done else ""

    def _setup(self) -> None:
        self._log = TellLog(rng_state(self.rng))
        self.generation, self.restarts, self._converged, self._asked = 0, 0, False, None
        self._cma = self._new_search(self.config.population)

    def _new_search(self, population: int | None):
        self._search_best, self._search_progress = -math.inf, self.generation
        cmaes = _import_cmaes()
        dim = self.problem.dimension
        mean = self.rng.random(dim) if self.config.initial_mean == "random" else np.full(dim, 0.5)
        seed = int(self.rng.integers(_SEED_LIMIT))
        bounds = np.tile([0.0, 1.0], (dim, 1))
        return cmaes.CMA(
            mean=mean,
            sigma=float(self.config.sigma),
            bounds=bounds,
            n_max_resampling=self.config.max_resampling,
            seed=seed,
            population_size=population,
            lr_adapt=self.config.lr_adapt,
        )

    def _ask(self) -> NDArray[np.float64]:
        unit = np.stack([self._cma.ask() for _ in range(self._cma.population_size)])
        lower, upper = self.problem.lower, self.problem.upper
        self._asked = np.clip(lower + unit * (upper - lower), lower, upper)
        return self._asked.copy()

    def _tell(self, candidates, fitness: NDArray[np.float64], grad) -> None:
        x = np.asarray(candidates, dtype=np.float64)
        self._bound(self._log, "tell log").record(self._bound(self._asked, "asked batch"), x, fitness, grad)
        lower, upper = self.problem.lower, self.problem.upper
        unit = np.clip((x - lower) / (upper - lower), 0.0, 1.0)
        values = minimisation_values(fitness)
        self._cma.tell([(u, float(v)) for u, v in zip(unit, values, strict=True)])
        self.generation += 1
        finite = np.asarray(fitness, dtype=np.float64)[np.isfinite(fitness)]
        if finite.size and float(finite.max()) > self._search_best + self.config.stagnation_tolerance:
            self._search_best, self._search_progress = float(finite.max()), self.generation
        if self._cma.should_stop() or self._stalled():
            if self.config.restart == "none":
                self._converged = True
            else:
                grown = math.ceil(self._cma.population_size * self.config.population_growth)
                self._cma = self._new_search(grown)
                self.restarts += 1

    def _stalled(self) -> bool:
        """The current search's best has not progressed in ``stagnation`` generations (never with 0)."""
        return 0 < self.config.stagnation <= self.generation - self._search_progress

    # -- checkpoints -----------------------------------------------------------------------------------------
    def _state_dict(self) -> dict:
        return {"log": self._bound(self._log, "tell log").to_dict()}

    def _load_state_dict(self, state: Mapping[str, Any]) -> None:
        initial, batches, digest = TellLog.batches_from_dict(state["log"])
        saved_rng = self.rng.bit_generator.state
        self.rng = rng_from_state(initial)
        self._setup()
        for batch in batches:
            asked = self._ask()
            if batch.fitness.shape != (len(asked),):
                raise ValueError(
                    f"optimizer state (cmaes): batch {self.generation}: expected {len(asked)} fitness values, "
                    f"got {batch.fitness.shape}"
                )
            self._tell(asked if batch.candidates is None else batch.candidates, batch.fitness, batch.grad)
        check_replay(self.name, self._bound(self._log, "tell log"), digest, self.rng, saved_rng)
