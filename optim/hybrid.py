"""``hybrid``: the GA evolves structure; every K generations its elites' continuous parameters are refined by a
few gradient steps on the differentiable rollout.

Composition, not copy: a :class:`~crawlies.optim.ga.GeneticAlgorithm` runs the generations. After every
``refine_every``-th generation the ``refine_count`` best individuals become the starts of a
:class:`~crawlies.optim.gradient.StepRule` (Adam with acceptance on the true fitness) on their
parameters — an op-code program's magnitudes and durations with its structure fixed
(:class:`~crawlies.optim.parameter_problem.OpcodeParameterProblem`), or the CPG vector
(:class:`~crawlies.optim.parameter_problem.CpgParameterProblem`). The refinement runs through the same
ask/tell protocol: ``ask`` returns the refined candidates as genomes of the problem's kind, the run
loop scores them, and ``tell`` accepts or backtracks. Then the results are written back:

- Lamarckian (default): an improved elite's genome and fitness replace the original in the population;
- Baldwinian: only the fitness is credited; the genome stays as evolved.

Budgets count rollouts: each candidate the run loop scores is one; each gradient (the backward pass of
one refined candidate) is charged as one more to ``problem.rollouts``, and ``next_batch_rollouts``
includes them (a GA generation that starts a refinement: up to ``refine_count`` more), so the run loop's
budget check never lets a run overshoot.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, cast

import numpy as np
from numpy.typing import NDArray

from crawlies.kernels.gradient.simulator import GradientSettings
from crawlies.optim.base import Optimizer, selection_fitness
from crawlies.optim.ga import GAConfig, GeneticAlgorithm
from crawlies.optim.gradient import GradientConfig, StepRule
from crawlies.optim.parameter_problem import (
    REFINEMENT_SETTINGS,
    CpgParameterProblem,
    OpcodeParameterProblem,
    diff_simulator_for,
)
from crawlies.optim.problem import VECTOR_CONTROLLERS, ControllerProblem


@dataclass(frozen=True)
class HybridConfig:
    """Hyperparameters of :class:`HybridOptimizer`.

    Attributes:
        ga: The GA's configuration.
        refine_every: Refine after every this many generations (K >= 1).
        refine_count: How many of the best individuals are refined each time.
        refine_steps: Gradient steps (proposals scored) per refinement.
        step: Step rule of the refinement (method, learning rate, normalisation; ``starts`` and
            ``iterations`` are not used).
        gradient: Smoothing and truncation of the differentiable rollout (default: truncated 1 s windows).
        lamarckian: Write refined genomes back (``False``: Baldwinian, credit the fitness only).
    """

    #: Where ``crawlies evolve``'s population and generations go (see :mod:`crawlies.runs`).
    EVOLVE_KEYS: ClassVar[Mapping[str, str]] = {"population": "ga.population", "generations": "ga.generations"}

    ga: GAConfig = field(default_factory=GAConfig)
    refine_every: int = 3
    refine_count: int = 8
    refine_steps: int = 6
    step: GradientConfig = field(default_factory=lambda: GradientConfig(learning_rate=0.05))
    gradient: GradientSettings = REFINEMENT_SETTINGS
    lamarckian: bool = True

    def __post_init__(self) -> None:
        for name in ("refine_every", "refine_count", "refine_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"HybridConfig.{name}: expected an integer >= 1, got {v!r}")
        for name, kind in (("ga", GAConfig), ("step", GradientConfig), ("gradient", GradientSettings)):
            value = getattr(self, name)
            if not isinstance(value, kind):
                raise TypeError(f"HybridConfig.{name}: expected a {kind.__name__}, got {type(value).__name__}")
        if not isinstance(self.lamarckian, bool):
            raise ValueError(f"HybridConfig.lamarckian: expected true or false, got {self.lamarckian!r}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def planned_iterations(self) -> int:
        """Batches after the first: the GA's generations plus ``refine_steps`` after every ``refine_every``-th."""
        return self.ga.generations + (self.ga.generations // self.refine_every) * self.refine_steps


class HybridOptimizer(Optimizer):
    """GA over structure + Lamarckian (or Baldwinian) gradient refinement of the elites' parameters.

    Needs a :class:`~crawlies.optim.problem.ControllerProblem` of controller ``"opcodes"``, ``"cpg"`` or ``"gait"``
    (it reads ``problem.evaluator`` to build the differentiable twin).
    """

    name = "hybrid"
    genome_kinds = ("opcodes", "vector")

    def __init__(self, config: HybridConfig | None = None) -> None:
        super().__init__()
        self.config = config or HybridConfig()
        self.ga = GeneticAlgorithm(self.config.ga)
        self.refinements = 0  # completed refinements
        self.improved = 0  # elites whose fitness a refinement raised
        self._refine: dict[str, Any] | None = None

    # -- protocol ----------------------------------------------------------------------------------------
    @property
    def next_batch_size(self) -> int:
        return len(self._refine["rows"]) if self._refine is not None else self.ga.next_batch_size

    @property
    def next_batch_rollouts(self) -> int:
        """The batch plus the backward passes its tell may charge (one per refined elite that needs a gradient)."""
        if self._refine is not None:
            rows = len(self._refine["rows"])
            return rows + (rows if self._refine["steps_left"] > 1 else 0)
        generation = self.ga.generation + 1  # the generation this batch completes
        refines = generation > 0 and generation % self.config.refine_every == 0
        return self.ga.next_batch_size + (min(self.config.refine_count, self.ga.config.population) if refines else 0)

    @property
    def done(self) -> bool:
        return self._refine is None and self.ga.done

    @property
    def stop_reason(self) -> str:
        return self.ga.stop_reason if self.done else ""

    def population_fitness(self) -> NDArray[np.float64]:
        return self.ga.population_fitness()

    def _setup(self) -> None:
        p = self.problem
        controller = getattr(p, "controller", None)
        if controller not in ("opcodes", *VECTOR_CONTROLLERS) or not hasattr(p, "evaluator"):
            raise ValueError(f"hybrid: expected a ControllerProblem for opcodes, cpg or gait, got {type(p).__name__} "
                             f"with controller {controller!r}")
        self.diff = diff_simulator_for(p.evaluator, self.config.gradient)
        self.refinements, self.improved, self._refine = 0, 0, None

    def setup(self, problem, *, seed: int) -> None:
        """As :meth:`Optimizer.setup`; the GA gets the same seed, so a GA run with it starts identically."""
        super().setup(problem, seed=seed)
        self.ga.setup(problem, seed=seed)

    def _ask(self):
        if self._refine is None:
            return self.ga.ask()
        return self._genomes(self._refine["proposal"])

    def _tell(self, candidates, fitness: NDArray[np.float64], grad) -> None:
        if self._refine is None:
            self.ga.tell(candidates, fitness)
            if self.ga.generation > 0 and self.ga.generation % self.config.refine_every == 0:
                self._begin_refinement()
        else:
            self._continue_refinement(fitness)

    # -- refinement --------------------------------------------------------------------------------------
    def _subproblem(self, rows: NDArray[np.int64]):
        p = cast(ControllerProblem, self.problem)  # setup() accepts controller problems only
        if p.controller == "opcodes":
            return OpcodeParameterProblem(p.evaluator, [self.ga.population[int(i)] for i in rows], opcodes=p.opcodes,
                                          diff=self.diff)
        return CpgParameterProblem(p.evaluator, cpg=p.cpg, diff=self.diff, controller=p.controller, gait=p.gait)

    def _start_points(self, sub, rows: NDArray[np.int64]) -> NDArray[np.float64]:
        if isinstance(sub, OpcodeParameterProblem):
            return sub.initial_genomes()
        return np.stack([np.asarray(self.ga.population[int(i)], dtype=np.float64) for i in rows])

    def _genomes(self, x: NDArray[np.float64]):
        sub = self._bound(self._refine, "refinement")["sub"]
        if isinstance(sub, OpcodeParameterProblem):
            return [sub.decode(row, i) for i, row in enumerate(x)]
        return x.copy()

    def _charged_gradient(self, sub, x: NDArray[np.float64], rows: NDArray[np.bool_]) -> NDArray[np.float64]:
        """Gradient at ``x[rows]`` (zeros elsewhere), charged to the run's problem (a backward pass each)."""
        g = np.zeros_like(x)
        if rows.any():
            g[rows] = sub.gradient(x[rows], rows=np.flatnonzero(rows))
            self.problem.rollouts += int(rows.sum())
        return g

    def _begin_refinement(self) -> None:
        order = np.argsort(-selection_fitness(self.ga.fitness), kind="stable")
        rows = order[: min(self.config.refine_count, len(order))]
        sub = self._subproblem(rows)
        x0 = self._start_points(sub, rows)
        rule = StepRule(self.config.step, sub.lower, sub.upper)
        f0 = self.ga.fitness[rows].copy()
        rule.begin(x0, f0, self._charged_gradient(sub, x0, np.isfinite(selection_fitness(f0))))
        self._refine = {"rows": rows, "sub": sub, "rule": rule, "initial": f0, "steps_left": self.config.refine_steps,
                        "proposal": rule.propose()}

    def _continue_refinement(self, fitness: NDArray[np.float64]) -> None:
        r = self._bound(self._refine, "refinement")
        rule, x = r["rule"], r["proposal"]
        r["steps_left"] -= 1
        accepted = rule.accepts(fitness)
        need = accepted if r["steps_left"] > 0 else np.zeros_like(accepted)
        rule.update(x, fitness, self._charged_gradient(r["sub"], x, need))
        if r["steps_left"] > 0:
            r["proposal"] = rule.propose()
            return
        self._write_back()

    def _write_back(self) -> None:
        r = self._bound(self._refine, "refinement")
        rule, rows = r["rule"], r["rows"]
        better = rule.best_f > selection_fitness(r["initial"])
        refined = self._genomes(rule.best_x)
        for j in np.flatnonzero(better):
            i = int(rows[j])
            if self.config.lamarckian:
                self.ga.population[i] = np.array(refined[j]) if self.problem.genome_kind == "vector" else refined[j]
            self.ga.fitness[i] = rule.best_f[j]
        self.improved += int(better.sum())
        self.refinements += 1
        self._refine = None

    # -- checkpoints -------------------------------------------------------------------------------------
    def _state_dict(self) -> dict:
        refine = None
        if self._refine is not None:
            r = self._refine
            refine = {"rows": r["rows"].tolist(), "rule": r["rule"].state_dict(), "initial": r["initial"].tolist(),
                      "steps_left": r["steps_left"], "proposal": r["proposal"].tolist()}
        return {"ga": self.ga.state_dict(), "refinements": self.refinements, "improved": self.improved,
                "refine": refine}

    def _load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.diff = diff_simulator_for(cast(ControllerProblem, self.problem).evaluator, self.config.gradient)
        self.ga.load_state_dict(self.problem, state["ga"])
        self.refinements, self.improved = int(state["refinements"]), int(state["improved"])
        self._refine = None
        if state["refine"] is not None:
            s = state["refine"]
            rows = np.asarray(s["rows"], dtype=np.int64)
            sub = self._subproblem(rows)
            rule = StepRule(self.config.step, sub.lower, sub.upper)
            rule.load_state_dict(s["rule"])
            self._refine = {"rows": rows, "sub": sub, "rule": rule, "initial": np.asarray(s["initial"], dtype=float),
                            "steps_left": int(s["steps_left"]), "proposal": np.asarray(s["proposal"], dtype=float)}
