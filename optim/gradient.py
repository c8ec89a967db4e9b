"""``grad``: multi-start Adam (or plain gradient ascent) on a continuous problem, behind the ask/tell protocol.

Each of ``starts`` independent starts keeps its best point. Every iteration ``ask`` returns one proposal
per start, ``tell`` takes their fitness and gradient (``grad`` of shape (batch, dimension)), and each
start moves in normalised coordinates z = (x − lower) / (upper − lower):

- the raw gradient is optionally scaled to unit norm and/or clipped (taped gradients over long
  horizons span many orders of magnitude, see benchmarks/diff.md), then
- Adam (Kingma & Ba 2015, Algorithm 1: m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g², step = α m̂ / (√v̂ + ε))
  or plain ascent (step = α g) gives the step direction;
- with ``accept_only_improvements`` a proposal whose *true* fitness is not better than the start's
  best is rejected: the start goes back to its best point and halves its step (a backtracking line
  search along the same direction), so the reported fitness never gets worse.

Gradients come from ``tell(..., grad=...)``; if the caller passes none, a problem with
``has_gradient`` is asked for ``problem.gradient(x)`` (one more rollout per candidate, see
:mod:`crawlies.optim.parameter_problem`), and any other problem gets central finite differences:
``ask`` then appends ±h probes along every coordinate (2·dimension extra rows per start). Under
:func:`~crawlies.optim.base.run`, which passes no gradient, those backward passes are counted by the
problem while told; ``next_batch_rollouts`` (one per start on top of the batch) lets the budget check
count them beforehand, so a run never overshoots its rollout budget.

A start whose step has shrunk below ``min_learning_rate`` restarts from a random point of the box.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, ClassVar, cast

import numpy as np
from numpy.typing import NDArray

from crawlies.optim.base import Optimizer, selection_fitness
from crawlies.optim.parameter_problem import GradientMixin

METHODS = ("adam", "ascent")


@dataclass(frozen=True)
class GradientConfig:
    """Hyperparameters of :class:`GradientOptimizer` (and of the hybrid's refinement).

    Attributes:
        starts: Independent starts (the batch size).
        iterations: Iterations after the initial evaluation of the starts.
        method: ``"adam"`` or ``"ascent"``.
        learning_rate: Step α in normalised coordinates (fraction of each parameter's range).
        beta1, beta2, epsilon: Adam's moment decays and denominator guard.
        normalize: Scale each candidate's gradient (normalised coordinates) to unit norm first.
        clip_norm: Then clip its norm to this (``None``: no clipping).
        accept_only_improvements: Reject proposals whose true fitness does not improve (backtrack).
        shrink: Step-size factor after a rejected proposal.
        min_learning_rate: A start whose step fell below this restarts from a random point.
        fd_step: Finite-difference fallback: probe offset in normalised coordinates.
    """

    #: Where ``crawlies evolve``'s population and generations go (see :mod:`crawlies.runs`).
    EVOLVE_KEYS: ClassVar[Mapping[str, str]] = {"population": "starts", "generations": "iterations"}

    starts: int = 8
    iterations: int = 30
    method: str = "adam"
    learning_rate: float = 0.05
    beta1: float = 0.9
    beta2: float = 0.999
    epsilon: float = 1e-8
    normalize: bool = True
    clip_norm: float | None = None
    accept_only_improvements: bool = True
    shrink: float = 0.5
    min_learning_rate: float = 1e-4
    fd_step: float = 1e-4

    def __post_init__(self) -> None:
        def fail(name: str, expected: str) -> None:
            raise ValueError(f"GradientConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

        for name in ("starts", "iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < (1 if name == "starts" else 0):
                fail(name, f"an integer >= {1 if name == 'starts' else 0}")
        if self.method not in METHODS:
            fail("method", f"one of {METHODS}")
        for name, low, high in (("learning_rate", 0.0, math.inf), ("beta1", 0.0, 1.0), ("beta2", 0.0, 1.0),
                                ("epsilon", 0.0, math.inf), ("shrink", 0.0, 1.0), ("min_learning_rate", 0.0, math.inf),
                                ("fd_step", 0.0, 0.5)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (low <= v <= high):
                fail(name, f"a number in [{low}, {high}]")
        for name in ("learning_rate", "fd_step"):
            if getattr(self, name) <= 0:
                fail(name, "a positive number")
        for name in ("beta1", "beta2"):
            if getattr(self, name) >= 1:
                fail(name, "a number in [0, 1)")
        if self.clip_norm is not None and not (isinstance(self.clip_norm, (int, float)) and self.clip_norm > 0):
            fail("clip_norm", "a positive number or None")
        for name in ("normalize", "accept_only_improvements"):
            if not isinstance(getattr(self, name), bool):
                fail(name, "true or false")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


class StepRule:
    """Per-start Adam/ascent with acceptance on true fitness, in the box [lower, upper] (shape (D,)).

    Starts are rows. :meth:`begin` takes the starting points with their fitness and gradient;
    :meth:`propose` gives the next points; :meth:`update` takes their fitness and gradient.
    """

    def __init__(self, config: GradientConfig, lower: NDArray[np.float64], upper: NDArray[np.float64]) -> None:
        self.config = config
        self.lower, self.span = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64) - lower

    def begin(self, x: NDArray, fitness: NDArray, grad: NDArray) -> None:
        n, d = x.shape
        self.best_x, self.best_f = x.copy(), selection_fitness(fitness).copy()
        self.m, self.v = np.zeros((n, d)), np.zeros((n, d))
        self.t = np.zeros(n, dtype=np.int64)
        self.rate = np.full(n, self.config.learning_rate)
        self.direction = np.zeros((n, d))
        self._advance(np.ones(n, dtype=bool), grad)

    def _advance(self, rows: NDArray[np.bool_], grad: NDArray) -> None:
        """New step directions for ``rows`` from their gradient at their (new) best point."""
        c = self.config
        g = np.nan_to_num(np.asarray(grad, dtype=np.float64)[rows], nan=0.0, posinf=0.0, neginf=0.0) * self.span
        if c.normalize:
            norm = np.linalg.norm(g, axis=1, keepdims=True)
            g = g / np.where(norm > 0, norm, 1.0)
        if c.clip_norm is not None:
            g = g * np.minimum(1.0, c.clip_norm / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300))
        if c.method == "ascent":
            self.direction[rows] = g
            return
        self.t[rows] += 1
        t = self.t[rows][:, None]
        self.m[rows] = c.beta1 * self.m[rows] + (1 - c.beta1) * g
        self.v[rows] = c.beta2 * self.v[rows] + (1 - c.beta2) * g * g
        m_hat, v_hat = self.m[rows] / (1 - c.beta1**t), self.v[rows] / (1 - c.beta2**t)
        self.direction[rows] = m_hat / (np.sqrt(v_hat) + c.epsilon)

    def propose(self) -> NDArray[np.float64]:
        z = (self.best_x - self.lower) / self.span + self.rate[:, None] * self.direction
        return self.lower + np.clip(z, 0.0, 1.0) * self.span

    def accepts(self, fitness: NDArray) -> NDArray[np.bool_]:
        """Which proposals with this true fitness :meth:`update` will accept (their gradient is needed)."""
        f = selection_fitness(fitness)
        return f > self.best_f if self.config.accept_only_improvements else np.isfinite(f)

    def update(self, x: NDArray, fitness: NDArray, grad: NDArray) -> NDArray[np.bool_]:
        """Accept or reject each proposal; return which were accepted (only their ``grad`` rows are read)."""
        f = selection_fitness(fitness)
        accept = self.accepts(fitness)
        self.best_x[accept], self.best_f[accept] = x[accept], f[accept]
        self.rate[~accept] *= self.config.shrink
        if accept.any():
            self._advance(accept, grad)
        return accept

    def stalled(self) -> NDArray[np.bool_]:
        return self.rate < self.config.min_learning_rate

    def restart(self, rows: NDArray[np.bool_], x: NDArray, fitness: NDArray, grad: NDArray) -> None:
        """Start ``rows`` afresh at ``x`` (all rows given; only ``rows`` are used)."""
        self.best_x[rows], self.best_f[rows] = x[rows], selection_fitness(fitness)[rows]
        self.m[rows], self.v[rows], self.t[rows] = 0.0, 0.0, 0
        self.rate[rows] = self.config.learning_rate
        self._advance(rows, grad)

    def state_dict(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("best_x", "best_f", "m", "v", "t", "rate", "direction")}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        for k in ("best_x", "best_f", "m", "v", "rate", "direction"):
            setattr(self, k, np.asarray(state[k], dtype=np.float64))
        self.t = np.asarray(state["t"], dtype=np.int64)


class GradientOptimizer(Optimizer):
    """Multi-start gradient ascent on a vector problem (see the module docstring)."""

    name = "grad"
    genome_kinds = ("vector",)

    def __init__(self, config: GradientConfig | None = None) -> None:
        super().__init__()
        self.config = config or GradientConfig()
        self.iteration = -1  # last completed iteration; -1 before the starts are evaluated
        self.rule = StepRule(self.config, np.zeros(1), np.ones(1))
        self._centers = np.zeros((0, 0))
        self._fresh = np.zeros(0, dtype=bool)  # rows of _centers that restart instead of stepping

    # -- protocol ----------------------------------------------------------------------------------------
    @property
    def _finite_differences(self) -> bool:
        return not getattr(self.problem, "has_gradient", False)

    @property
    def next_batch_size(self) -> int:
        d = self.problem.dimension if self.is_bound else 0
        return self.config.starts * (1 + 2 * d if self._finite_differences else 1)

    @property
    def next_batch_rollouts(self) -> int:
        """The batch plus, told without ``grad``, at most one backward pass per start."""
        return self.next_batch_size + (0 if self._finite_differences else self.config.starts)

    @property
    def done(self) -> bool:
        return self.iteration >= self.config.iterations

    @property
    def stop_reason(self) -> str:
        return f"{self.config.iterations} iterations completed" if self.done else ""

    def population_fitness(self) -> NDArray[np.float64]:
        return self.rule.best_f if self.iteration >= 0 else np.zeros(0)

    def _setup(self) -> None:
        p = self.problem
        self.iteration = -1
        self.rule = StepRule(self.config, p.lower, p.upper)
        self._centers = self._random_points(self.config.starts)
        initial = getattr(p, "initial_genomes", None)
        if initial is not None:
            x0 = np.asarray(initial(), dtype=np.float64)[: self.config.starts]
            self._centers[: len(x0)] = x0
        self._fresh = np.ones(self.config.starts, dtype=bool)

    def _random_points(self, count: int) -> NDArray[np.float64]:
        p = self.problem
        return np.stack([np.clip(p.random_genome(self.rng), p.lower, p.upper) for _ in range(count)])

    def _ask(self) -> NDArray[np.float64]:
        if not self._finite_differences:
            return self._centers.copy()
        h = self.config.fd_step * (self.problem.upper - self.problem.lower)
        probes = [self._centers]
        for sign in (1.0, -1.0):
            for i in range(self.problem.dimension):
                step = np.zeros(self.problem.dimension)
                step[i] = sign * h[i]
                probes.append(np.clip(self._centers + step, self.problem.lower, self.problem.upper))
        return np.concatenate(probes)

    def _tell(self, candidates, fitness: NDArray[np.float64], grad) -> None:
        b = self.config.starts
        x, f = np.asarray(candidates, dtype=np.float64)[:b], fitness[:b]
        if grad is not None:
            g = np.asarray(grad, dtype=np.float64)[:b]
        elif self._finite_differences:
            g = self._fd_gradient(np.asarray(candidates, dtype=np.float64), selection_fitness(fitness))
        else:
            # Only accepted proposals and fresh starts step from their gradient: ask for no other.
            need = np.ones(b, dtype=bool) if self.iteration < 0 else self.rule.accepts(f) | self._fresh
            g = np.zeros_like(x)
            if need.any():
                g[need] = self._gradient(x, need)
        if self.iteration < 0:
            self.rule.begin(x, f, g)
        else:
            fresh = self._fresh
            self.rule.update(np.where(fresh[:, None], self.rule.best_x, x), np.where(fresh, -np.inf, f), g)
            if fresh.any():
                self.rule.restart(fresh, x, f, g)
        self._fresh = self.rule.stalled()
        self._centers = self.rule.propose()
        if self._fresh.any():
            self._centers[self._fresh] = self._random_points(int(self._fresh.sum()))
        self.iteration += 1

    def _gradient(self, x: NDArray[np.float64], need: NDArray[np.bool_]) -> NDArray[np.float64]:
        """The problem's gradient at ``x[need]`` (all of ``x`` if the problem cannot take batch positions)."""
        if isinstance(self.problem, GradientMixin):
            return self.problem.gradient(x[need], rows=np.flatnonzero(need))
        return cast(Any, self.problem).gradient(x)[need]  # has_gradient problems have gradient(x)

    def _fd_gradient(self, x: NDArray[np.float64], f: NDArray[np.float64]) -> NDArray[np.float64]:
        b, d = self.config.starts, self.problem.dimension
        xp, xm = x[b : b + b * d].reshape(d, b, d), x[b + b * d :].reshape(d, b, d)
        fp, fm = f[b : b + b * d].reshape(d, b), f[b + b * d :].reshape(d, b)
        dx = np.einsum("ibi->bi", xp - xm)
        with np.errstate(invalid="ignore", divide="ignore"):
            g = ((fp - fm).T / np.where(dx > 0, dx, 1.0)) * (dx > 0)
        return np.where(np.isfinite(g), g, 0.0)

    # -- checkpoints -------------------------------------------------------------------------------------
    def _state_dict(self) -> dict:
        rule = self.rule.state_dict() if self.iteration >= 0 else None
        return {"iteration": self.iteration, "centers": self._centers.tolist(), "fresh": self._fresh.tolist(),
                "rule": rule}

    def _load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.rule = StepRule(self.config, self.problem.lower, self.problem.upper)
        self.iteration = int(state["iteration"])
        self._centers = np.asarray(state["centers"], dtype=np.float64)
        self._fresh = np.asarray(state["fresh"], dtype=bool)
        if state["rule"] is not None:
            self.rule.load_state_dict(state["rule"])
        if self._centers.shape != (self.config.starts, self.problem.dimension):
            raise ValueError(
                f"grad state: centers: expected shape ({self.config.starts}, {self.problem.dimension}), "
                f"got {self._centers.shape}"
            )
