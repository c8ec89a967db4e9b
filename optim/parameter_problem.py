"""Continuous problems with gradients: an op-code program's magnitudes and durations for a fixed structure,
and the CPG controller's unit-box vector.

Gradient interface (what ``grad``, ``hybrid`` and NLopt's LD_* algorithms call)::

    problem.has_gradient                     # True
    problem.evaluate_with_grad(X)            # X: (B, D) -> (fitness (B,), grad (B, D)); +2 rollouts per row
    problem.gradient(X, rows=None)           # grad (B, D) alone; +1 rollout per row (the backward pass);
                                             # rows: batch positions of X's rows (op-code problems with
                                             # several structures decode row i with structure rows[i])

Fitness is always the true one: the forward :class:`~crawlies.kernels.evaluate.Evaluator` (fused
kernel), exactly what :meth:`evaluate` returns. The gradient comes from the differentiable rollout
(:class:`~crawlies.kernels.gradient.simulator.DiffSimulator`), smoothed and truncated as its
:class:`~crawlies.kernels.gradient.simulator.GradientSettings` say, so it is a *surrogate* direction for the true
fitness: optimizers should accept a step only when the true fitness improves (``grad`` does). Rows of a
failed rollout, or whose gradient is not finite, get a zero gradient.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from crawlies.kernels.gradient.simulator import DiffSimulator, GradientSettings
from crawlies.optim.genomes import CpgConfig, CpgProgram, GaitConfig, OpcodeConfig, OpcodeProgram, cpg_vector_gradient
from crawlies.optim.problem import VECTOR_CONTROLLERS, ControllerProblem, FunctionProblem, Problem

if TYPE_CHECKING:
    from crawlies.kernels.evaluate import Evaluator


#: Gradient settings when a problem is given none: truncated 1 s windows, op-code ramps of 20 ms. Over 10 s
#: horizons these refined GA elites' true fitness best overall (benchmarks/diff.md, "refine"); the exact
#: gradient is ``GradientSettings()``.
REFINEMENT_SETTINGS = GradientSettings(temperature=0.02, window_seconds=1.0)


def diff_simulator_for(evaluator: Evaluator, settings: GradientSettings | None = None) -> DiffSimulator:
    """The differentiable twin of ``evaluator`` (same creature, task, physics, horizon, device and CPU threads)."""
    return DiffSimulator(evaluator.creature, evaluator.task, options=evaluator.options, seconds=evaluator.seconds,
                         device=evaluator.device, settings=settings or REFINEMENT_SETTINGS,
                         threads=getattr(evaluator, "threads", None))


class GradientMixin:
    """``evaluate_with_grad`` and rollout accounting on top of a problem's ``evaluate`` and ``_gradient``."""

    has_gradient = True

    if TYPE_CHECKING:  # provided by the Problem the mixin is combined with
        rollouts: int
        dimension: int

        def evaluate(self, genomes: Sequence[Any] | NDArray[np.float64]) -> NDArray[np.float64]: ...

    def gradient(self, genomes: NDArray[np.float64], *,
                 rows: Sequence[int] | NDArray[np.integer] | None = None) -> NDArray[np.float64]:
        """d fitness / d genome, shape (B, D); counts one rollout (the backward pass) per row.

        Args:
            genomes: Shape (B, D).
            rows: Which batch position each genome holds (default ``range(B)``); only problems whose
                decoding depends on the position (several op-code structures) use it.
        """
        x = self._check_batch(genomes)
        positions = np.arange(len(x)) if rows is None else np.asarray(rows, dtype=np.int64)
        if positions.shape != (len(x),):
            raise ValueError(f"rows: expected {len(x)} batch positions, got shape {positions.shape}")
        g = self._gradient(x, positions)
        self.rollouts += len(x)
        return g

    def evaluate_with_grad(self, genomes: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """True fitness (B,) and its gradient (B, D); counts two rollouts per row."""
        x = self._check_batch(genomes)
        return self.evaluate(x), self.gradient(x)

    def _check_batch(self, genomes) -> NDArray[np.float64]:
        x = np.asarray(genomes, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.dimension or len(x) == 0:
            raise ValueError(f"genomes: expected shape (batch >= 1, {self.dimension}), got {x.shape}")
        return x

    def _gradient(self, x: NDArray[np.float64], rows: NDArray[np.int64]) -> NDArray[np.float64]:
        raise NotImplementedError


class CpgParameterProblem(GradientMixin, ControllerProblem):
    """A unit-box genome that decodes to a CPG program — the CPG controller's own, or the gait controller's
    (as ``ControllerProblem(evaluator, controller)``) — with gradients: the gait's through the transpose of
    its linear decoding (:meth:`~crawlies.optim.genomes.GaitLayout.vector_gradient`).

    Args:
        evaluator: Scores programs (fixes creature, task, physics and duration).
        cpg: Bounds of the CPG genome.
        controller: ``"cpg"`` or ``"gait"``.
        gait: Bounds of the gait genome.
        settings: Smoothing and truncation of the gradient (``None``: :data:`REFINEMENT_SETTINGS`).
        diff: A differentiable simulator to share (``None``: one from ``evaluator`` and ``settings``).
        initial: Starting genomes an optimizer may begin from (:meth:`initial_genomes`), shape (k, D).
    """

    def __init__(self, evaluator: Evaluator, *, cpg: CpgConfig | None = None,
                 settings: GradientSettings | None = None, diff: DiffSimulator | None = None,
                 initial: NDArray[np.float64] | None = None, controller: str = "cpg",
                 gait: GaitConfig | None = None) -> None:
        if controller not in VECTOR_CONTROLLERS:
            raise ValueError(f"controller: expected one of {VECTOR_CONTROLLERS}, got {controller!r}")
        super().__init__(evaluator, controller, cpg=cpg, gait=gait)
        self.diff = diff or diff_simulator_for(evaluator, settings)
        self.initial = np.zeros((0, self.dimension)) if initial is None else self._check_batch(initial).copy()

    def initial_genomes(self) -> NDArray[np.float64]:
        """The ``initial`` genomes given (possibly none), shape (k, D)."""
        return self.initial.copy()

    def _gradient(self, x: NDArray[np.float64], rows: NDArray[np.int64]) -> NDArray[np.float64]:
        result = self.diff.gradient([cast(CpgProgram, self.decode(row)) for row in x])
        layout = self.layout
        g = np.stack([layout.vector_gradient(gi) if layout is not None else cpg_vector_gradient(gi, self.cpg)
                      for gi in result.gradients])
        # from_vector clips to the unit box: outside it the fitness does not change.
        return np.where((x < 0.0) | (x > 1.0), 0.0, g)


class OpcodeParameterProblem(GradientMixin, Problem):
    """Magnitudes and durations of op-code programs of fixed structure (kinds, targets, order).

    The genome is ``OpcodeProgram.parameters()``: (magnitude, duration) per op, in the box
    [0, 1] × [``min_duration``, ``max_duration``]. With several structures (the hybrid refines several
    elites at once) row i of every batch belongs to structure i, and genomes are zero-padded to the
    longest structure (padding has zero gradient and no effect).

    Args:
        evaluator: Scores programs.
        structures: One program, or one per batch row; only its kinds, targets and order are fixed.
        opcodes: Duration bounds (``OpcodeConfig``).
        settings: Smoothing and truncation of the gradient (``None``: :data:`REFINEMENT_SETTINGS`).
        diff: A differentiable simulator to share (``None``: one from ``evaluator`` and ``settings``).
    """

    genome_kind = "vector"

    def __init__(self, evaluator: Evaluator, structures: OpcodeProgram | Sequence[OpcodeProgram], *,
                 opcodes: OpcodeConfig | None = None, settings: GradientSettings | None = None,
                 diff: DiffSimulator | None = None) -> None:
        super().__init__()
        self.structures = (structures,) if isinstance(structures, OpcodeProgram) else tuple(structures)
        if not self.structures or not all(isinstance(s, OpcodeProgram) for s in self.structures):
            raise TypeError("structures: expected an OpcodeProgram or a non-empty sequence of them")
        self.evaluator = evaluator
        self.opcodes = opcodes or OpcodeConfig()
        self.diff = diff or diff_simulator_for(evaluator, settings)
        self.dimension = 2 * max(len(s.ops) for s in self.structures)
        pairs = self.dimension // 2
        self.lower = np.tile([0.0, self.opcodes.min_duration], pairs)
        self.upper = np.tile([1.0, self.opcodes.max_duration], pairs)

    def initial_genomes(self) -> NDArray[np.float64]:
        """Each structure's own parameters (clipped into the box, padded), shape (structures, D)."""
        x = np.zeros((len(self.structures), self.dimension))
        for i, s in enumerate(self.structures):
            p = s.parameters()
            x[i, : p.size] = p
        return np.clip(x, self.lower, self.upper)

    def random_genome(self, rng: np.random.Generator) -> NDArray[np.float64]:
        return self.lower + rng.random(self.dimension) * (self.upper - self.lower)

    def decode(self, x: NDArray[np.float64], row: int = 0) -> OpcodeProgram:
        """Structure ``row`` with the parameters ``x`` (clipped into the box)."""
        s = self.structures[row % len(self.structures)]
        return s.with_parameters(np.asarray(x)[: 2 * len(s.ops)], self.opcodes)

    def _programs(self, genomes, rows: NDArray[np.int64] | None = None) -> list[OpcodeProgram]:
        x = np.asarray(genomes, dtype=np.float64).reshape(len(genomes), self.dimension)
        if rows is None:
            if len(self.structures) > 1 and len(x) != len(self.structures):
                raise ValueError(f"genomes: expected one row per structure ({len(self.structures)}), got {len(x)}")
            rows = np.arange(len(x))
        return [self.decode(row, int(i)) for i, row in zip(rows, x, strict=True)]

    def _score(self, genomes):
        score = self.evaluator.evaluate(self._programs(genomes))
        metrics = {"distance": score.distance, "body_lengths": score.body_lengths, "height_gain": score.height_gain,
                   "work": score.work, "failed": score.failed.astype(np.float64)}
        return score.fitness, metrics

    def _gradient(self, x: NDArray[np.float64], rows: NDArray[np.int64]) -> NDArray[np.float64]:
        result = self.diff.gradient(self._programs(x, rows))
        g = np.zeros_like(x)
        for i, gi in enumerate(result.gradients):
            g[i, : gi.size] = gi
        # with_parameters clips into the box: outside it the fitness does not change.
        return np.where((x < self.lower) | (x > self.upper), 0.0, g)


class SmoothFunctionProblem(GradientMixin, FunctionProblem):
    """A :class:`FunctionProblem` on ``sphere`` or ``rosenbrock`` with its analytic gradient (optimizer tests)."""

    def __init__(self, function: str, dimension: int, *, lower: float = -5.0, upper: float = 5.0) -> None:
        if function not in _GRADIENTS:
            raise ValueError(f"function: expected one of {sorted(_GRADIENTS)}, got {function!r}")
        super().__init__(function, dimension, lower=lower, upper=upper)
        self.function_name = function

    def _gradient(self, x: NDArray[np.float64], rows: NDArray[np.int64]) -> NDArray[np.float64]:
        return -_GRADIENTS[self.function_name](x)  # the fitness is minus the function


def _sphere_gradient(x: NDArray[np.float64]) -> NDArray[np.float64]:
    return 2.0 * x


def _rosenbrock_gradient(x: NDArray[np.float64]) -> NDArray[np.float64]:
    g = np.zeros_like(x)
    inner = x[:, 1:] - x[:, :-1] ** 2
    g[:, :-1] = -400.0 * x[:, :-1] * inner - 2.0 * (1.0 - x[:, :-1])
    g[:, 1:] += 200.0 * inner
    return g


_GRADIENTS = {"sphere": _sphere_gradient, "rosenbrock": _rosenbrock_gradient}
