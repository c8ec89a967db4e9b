"""The run loop's budget counts the backward passes that gradient-pulling optimizers charge while told."""

from __future__ import annotations

import pytest

from crawlies.creatures.library import builtin_creature
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.gradient.simulator import GradientSettings
from crawlies.kernels.tasks import Task
from crawlies.optim import (
    ControllerProblem,
    GAConfig,
    GradientConfig,
    GradientOptimizer,
    HybridConfig,
    HybridOptimizer,
    run,
)
from crawlies.optim.base import Status
from crawlies.optim.parameter_problem import SmoothFunctionProblem


@pytest.mark.parametrize("budget", range(4, 21))
def test_grad_never_overshoots_its_budget(budget):
    """grad on a gradient problem (a backward pass per start, pulled in tell) stays within every budget."""
    problem = SmoothFunctionProblem("sphere", 3)
    opt = GradientOptimizer(GradientConfig(starts=2, iterations=50))
    result = run(problem, opt, seed=0, budget_rollouts=budget)
    assert result.status is Status.BUDGET_EXHAUSTED
    assert result.rollouts <= budget
    assert result.rollouts > budget - opt.next_batch_rollouts  # and stops only when the next round might not fit


def test_next_batch_rollouts_is_the_batch_without_gradients():
    """Finite-difference grad pulls no backward pass: its next round costs exactly its batch."""
    problem = SmoothFunctionProblem("sphere", 3)
    problem.has_gradient = False
    opt = GradientOptimizer(GradientConfig(starts=2))
    opt.setup(problem, seed=0)
    assert opt.next_batch_rollouts == opt.next_batch_size == 2 * (1 + 2 * 3)


@pytest.mark.parametrize("budget", [30, 34, 37])
def test_hybrid_never_overshoots_its_budget(budget):
    """The hybrid's refinements (scored proposals plus their gradients) stay within the run's budget."""
    evaluator = Evaluator(builtin_creature("worm-2d"), Task("walk"), seconds=0.1, device="cpu", threads=1)
    opt = HybridOptimizer(
        HybridConfig(
            ga=GAConfig(population=8, generations=6, elite_count=2),
            refine_every=2,
            refine_count=2,
            refine_steps=2,
            gradient=GradientSettings(temperature=0.02, window_seconds=0.05),
        )
    )
    result = run(ControllerProblem(evaluator, "opcodes"), opt, seed=0, budget_rollouts=budget)
    assert result.rollouts <= budget
    assert opt.refinements >= 1
