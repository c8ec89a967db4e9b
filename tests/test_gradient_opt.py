"""Gradient problems, the ``grad`` optimizer and the ``hybrid`` GA + gradient refinement."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from conftest import gradient_error

from crawlies.creatures.library import builtin_creature
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.gradient.simulator import GradientSettings
from crawlies.kernels.tasks import Task
from crawlies.optim import (
    OPTIMIZERS,
    ControllerProblem,
    GAConfig,
    GradientConfig,
    GradientOptimizer,
    HybridConfig,
    HybridOptimizer,
    RunCheckpoint,
    Status,
    make_optimizer,
    run,
)
from crawlies.optim.genomes import OpcodeConfig, OpcodeProgram
from crawlies.optim.parameter_problem import CpgParameterProblem, OpcodeParameterProblem, SmoothFunctionProblem


@pytest.fixture(scope="module")
def biped_evaluator():
    return Evaluator(builtin_creature("biped-2d"), Task("walk"), seconds=0.15, device="cpu", threads=1)


def _trace(result):
    return [(r.iteration, r.best, r.median, r.rollouts) for r in result.trace]


# -- problems ------------------------------------------------------------------------------------------
def test_cpg_problem_gradient_matches_differences_of_the_true_fitness(biped_evaluator):
    """Without smoothing, the CPG problem's gradient is that of its true (fused-kernel) fitness."""
    problem = CpgParameterProblem(biped_evaluator)
    c = biped_evaluator.creature.channel_count
    rng = np.random.default_rng(0)
    # Small amplitudes and offsets keep the commands off the ±1 clamp, where the gradient is zero.
    x = np.concatenate([[0.5], rng.uniform(0.2, 0.35, c), rng.random(c), rng.uniform(0.45, 0.55, c)])[None]
    assert gradient_error(problem, x) < 0.05


def test_evaluate_with_grad_counts_two_rollouts_per_candidate(biped_evaluator):
    """evaluate_with_grad returns the true fitness and a (B, D) gradient and counts forward + backward."""
    problem = CpgParameterProblem(biped_evaluator)
    assert problem.has_gradient
    x = np.random.default_rng(1).random((3, problem.dimension))
    f, g = problem.evaluate_with_grad(x)
    assert f.shape == (3,) and g.shape == (3, problem.dimension) and np.all(np.isfinite(g))
    assert problem.rollouts == 6
    np.testing.assert_array_equal(f, problem.evaluate(x))
    with pytest.raises(ValueError, match=r"expected shape \(batch >= 1, "):
        problem.gradient(x[:, :2])


def test_opcode_problem_pads_structures_and_keeps_padding_gradient_zero(biped_evaluator):
    """Rows map to their own structure; padding beyond a shorter program has zero gradient and no effect."""
    spec = biped_evaluator.creature
    rng = np.random.default_rng(2)
    # Slots short enough that several act within the 0.15 s horizon (wave op-codes included).
    brief = {"min_duration": 0.03, "max_duration": 0.05}
    short = OpcodeProgram.random(rng, spec.actuator_count, 0, OpcodeConfig(min_ops=2, max_ops=2, **brief))
    long = OpcodeProgram.random(rng, spec.actuator_count, 0, OpcodeConfig(min_ops=5, max_ops=5, **brief))
    problem = OpcodeParameterProblem(biped_evaluator, [short, long], settings=GradientSettings(temperature=0.01))
    x = problem.initial_genomes()
    assert x.shape == (2, 10)
    np.testing.assert_array_equal(problem.evaluate(x), biped_evaluator.evaluate([short, long]).fitness)
    g = problem.gradient(x)
    assert np.all(g[0, 4:] == 0.0) and np.any(g[1] != 0.0)
    with pytest.raises(ValueError, match="one row per structure"):
        problem.evaluate(x[:1])


# -- grad ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["adam", "ascent"])
def test_grad_converges_on_sphere(method):
    """Multi-start Adam and gradient ascent with analytic gradients reach the sphere's optimum."""
    config = GradientConfig(starts=3, iterations=150, method=method, learning_rate=0.05)
    result = run(SmoothFunctionProblem("sphere", 5, lower=-2.0, upper=2.0), GradientOptimizer(config), seed=0)
    assert result.best_fitness > -1e-4
    assert result.status is Status.OPTIMIZER_DONE


def test_grad_improves_rosenbrock_and_never_reports_worse():
    """On Rosenbrock the best-so-far only improves and ends far below the starts' value."""
    problem = SmoothFunctionProblem("rosenbrock", 4, lower=-2.0, upper=2.0)
    result = run(problem, GradientOptimizer(GradientConfig(starts=4, iterations=200)), seed=1)
    best = [r.best for r in result.trace]
    assert all(b >= a for a, b in itertools.pairwise(best))
    assert best[-1] > -0.5 and best[-1] > 100 * best[0]


def test_grad_uses_told_gradients_and_fetches_missing_ones():
    """tell() with grad steps without extra rollouts; without grad the problem's gradient is asked (one each)."""
    problem = SmoothFunctionProblem("sphere", 3)
    opt = GradientOptimizer(GradientConfig(starts=2, iterations=5))
    opt.setup(problem, seed=0)
    x = opt.ask()
    f, g = problem.evaluate_with_grad(x)
    opt.tell(x, f, grad=g)
    assert problem.rollouts == 4
    y = opt.ask()
    opt.tell(y, problem.evaluate(y))
    assert 2 + 4 <= problem.rollouts <= 4 + 2 + 2


def test_grad_checkpoint_resumes_exactly_with_gradients():
    """A grad run on a gradient problem, checkpointed through JSON and resumed, ends like the full run."""
    def make():
        return SmoothFunctionProblem("rosenbrock", 3, lower=-2.0, upper=2.0)

    def opt():
        return GradientOptimizer(GradientConfig(starts=2, iterations=12, learning_rate=0.2, min_learning_rate=0.05))

    full = run(make(), opt(), seed=4)
    saved = {}

    def stop(progress):
        if progress.record.iteration == 5:
            saved["c"] = json.loads(json.dumps(progress.checkpoint().to_dict()))
            return True
        return None

    run(make(), opt(), seed=4, callbacks=[stop])
    resumed = run(make(), opt(), resume=RunCheckpoint.from_dict(saved["c"]))
    assert _trace(resumed) == _trace(full)


def test_registry_builds_grad_and_hybrid():
    """make_optimizer knows "grad" and "hybrid" and checks their config types."""
    assert {"grad", "hybrid"} <= set(OPTIMIZERS)
    assert isinstance(make_optimizer("grad", GradientConfig(starts=2)), GradientOptimizer)
    assert isinstance(make_optimizer("hybrid"), HybridOptimizer)
    with pytest.raises(TypeError, match="GradientConfig"):
        make_optimizer("grad", GAConfig())
    with pytest.raises(ValueError, match="learning_rate"):
        GradientConfig(learning_rate=0.0)


def test_grad_refines_a_cpg_walker(biped_evaluator):
    """grad on the CPG problem (taped gradients, acceptance on true fitness) improves every start."""
    problem = CpgParameterProblem(biped_evaluator)
    result = run(problem, GradientOptimizer(GradientConfig(starts=3, iterations=6, learning_rate=0.05)), seed=0)
    assert result.trace[-1].median > result.trace[0].median


# -- hybrid ----------------------------------------------------------------------------------------------
def _hybrid(lamarckian: bool = True, generations: int = 4) -> HybridOptimizer:
    return HybridOptimizer(HybridConfig(
        ga=GAConfig(population=8, generations=generations, elite_count=2), refine_every=2, refine_count=2,
        refine_steps=2, gradient=GradientSettings(temperature=0.02, window_seconds=0.1), lamarckian=lamarckian))


@pytest.fixture(scope="module")
def worm_evaluator():
    return Evaluator(builtin_creature("worm-2d"), Task("walk"), seconds=0.4, device="cpu", threads=1)


def test_hybrid_improves_over_its_initial_population(worm_evaluator):
    """GA + Lamarckian refinement ends above generation 0's best, with gradient rollouts in the budget."""
    opt = _hybrid()
    problem = ControllerProblem(worm_evaluator, "opcodes")
    result = run(problem, opt, seed=0)
    assert result.best_fitness > result.trace[0].best
    assert opt.refinements == 2
    ga_only = 8 + 4 * (8 - 2)
    assert result.rollouts > ga_only  # refinement candidates and their backward passes are charged


def test_baldwinian_credits_fitness_but_keeps_genomes(worm_evaluator):
    """Baldwinian refinement raises the elites' fitness and leaves their genomes as evolved."""
    opt = _hybrid(lamarckian=False, generations=2)
    problem = ControllerProblem(worm_evaluator, "opcodes")
    opt.setup(problem, seed=1)
    for _ in range(3):  # generations 0, 1, 2 (refinement starts after generation 2)
        batch = opt.ask()
        opt.tell(batch, problem.evaluate(batch))
    before = (list(opt.ga.population), opt.ga.fitness.copy())
    while not opt.done:
        batch = opt.ask()
        opt.tell(batch, problem.evaluate(batch))
    assert opt.ga.population == before[0]
    assert opt.improved > 0 and np.sum(opt.ga.fitness > before[1]) == opt.improved


def test_hybrid_checkpoint_resumes_exactly(worm_evaluator):
    """A hybrid run stopped mid-refinement and resumed from JSON ends exactly like the uninterrupted run."""
    full = run(ControllerProblem(worm_evaluator, "opcodes"), _hybrid(), seed=2)
    saved = {}

    def stop(progress):
        if progress.optimizer._refine is not None and "c" not in saved:
            saved["c"] = json.loads(json.dumps(progress.checkpoint().to_dict()))
            return True
        return None

    run(ControllerProblem(worm_evaluator, "opcodes"), _hybrid(), seed=2, callbacks=[stop])
    resumed = run(ControllerProblem(worm_evaluator, "opcodes"), _hybrid(),
                  resume=RunCheckpoint.from_dict(saved["c"]))
    assert _trace(resumed) == _trace(full)
    assert resumed.best_fitness == full.best_fitness


def test_hybrid_rejects_problems_without_an_evaluator():
    """The hybrid needs a controller problem (op-codes or CPG) to build the differentiable twin."""
    with pytest.raises(ValueError, match="hybrid: expected a ControllerProblem"):
        _hybrid().setup(SmoothFunctionProblem("sphere", 2), seed=0)
