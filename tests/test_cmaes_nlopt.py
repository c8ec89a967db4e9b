"""CMA-ES and NLopt: the protocol contract for the gradient algorithms (the others are in test_optim_contract.py),
convergence on sphere and Rosenbrock, lockstep batching, instance termination and exceptions, NaN penalties,
the registry."""

from __future__ import annotations

import json
import math
from typing import ClassVar

import nlopt
import numpy as np
import pytest

from crawlies.optim import OPTIMIZERS, FunctionProblem, RunCheckpoint, Status, make_optimizer, run
from crawlies.optim import nlopt_opt as nl
from crawlies.optim.cmaes_opt import CMAES, CMAESConfig, minimisation_values
from crawlies.optim.nlopt_opt import ALGORITHMS, GRADIENT_ALGORITHMS, NLoptConfig, NLoptOptimizer
from crawlies.optim.parameter_problem import SmoothFunctionProblem

CONTINUOUS = ("cmaes", *(nl.PREFIX + a for a in ALGORITHMS))
LOCAL = ("cmaes", *(nl.PREFIX + a for a in nl.LOCAL_ALGORITHMS + GRADIENT_ALGORITHMS))


def _gradient_opt(algorithm: str, **kw) -> NLoptOptimizer:
    settings = {"population": 3, "generations": 6, "maxeval": 4, **kw}
    return NLoptOptimizer(NLoptConfig(**settings), algorithm=algorithm)


def _trace(result):
    return [(r.iteration, r.best, r.median, r.rollouts) for r in result.trace]


class CountingProblem(FunctionProblem):
    """Sphere that records the size of every batch it scores."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.batches: list[int] = []

    def _score(self, genomes):
        self.batches.append(len(genomes))
        return super()._score(genomes)


# -- the contract for LD_* (needs a problem with gradients) -------------------------------------------------
@pytest.mark.parametrize("algorithm", GRADIENT_ALGORITHMS)
def test_gradient_algorithms_keep_the_contract(algorithm):
    """LD_*: ask shapes in the box, tell validation names sizes, NaN never best, same seed → same trace."""
    problem, opt = SmoothFunctionProblem("sphere", 4), _gradient_opt(algorithm)
    opt.setup(problem, seed=0)
    batch = opt.ask()
    assert batch.shape == (opt.next_batch_size, 4) == (3, 4)
    assert np.all(batch >= problem.lower) and np.all(batch <= problem.upper)
    with pytest.raises(RuntimeError, match=r"expected shape \(3,\).*got \(2,\)"):
        opt.tell(batch, np.zeros(2))
    with pytest.raises(RuntimeError, match=r"expected 3 .*got 2"):
        opt.tell(batch[:-1], np.zeros(3))
    f = np.array([np.nan, -1e9, np.nan])
    opt.tell(batch, f)  # the gradient comes from the problem
    assert opt.best_fitness == -1e9
    np.testing.assert_array_equal(opt.best_genome, batch[1])
    opt.close()
    a, b = (run(SmoothFunctionProblem("sphere", 4), _gradient_opt(algorithm), seed=5) for _ in range(2))
    assert _trace(a) == _trace(b) and a.status is Status.OPTIMIZER_DONE
    assert a.trace[0].rollouts == 2 * 3  # a forward and a backward pass per point


@pytest.mark.parametrize("algorithm", ["LD_LBFGS", "LD_MMA"])
def test_gradient_algorithm_checkpoint_resumes_exactly(algorithm):
    """An LD_* checkpoint (told fitness and gradients) through JSON resumes to the uninterrupted trace."""
    full = run(SmoothFunctionProblem("rosenbrock", 3), _gradient_opt(algorithm), seed=2)
    saved = {}

    def stop(progress):
        if progress.record.iteration == 2:
            saved["c"] = json.loads(json.dumps(progress.checkpoint().to_dict()))
            return True
        return None

    run(SmoothFunctionProblem("rosenbrock", 3), _gradient_opt(algorithm), seed=2, callbacks=[stop])
    resumed = run(SmoothFunctionProblem("rosenbrock", 3), _gradient_opt(algorithm),
                  resume=RunCheckpoint.from_dict(saved["c"]))
    assert _trace(resumed) == _trace(full)


def test_gradient_algorithm_needs_a_gradient_problem():
    """LD_* on a problem without gradients is a ValueError at setup naming has_gradient."""
    with pytest.raises(ValueError, match="has_gradient"):
        _gradient_opt("LD_LBFGS").setup(FunctionProblem("sphere", 3), seed=0)


def test_tell_with_other_points_is_a_runtime_error():
    """NLopt asked for its points: telling different candidates raises RuntimeError."""
    problem, opt = FunctionProblem("sphere", 3), NLoptOptimizer(NLoptConfig(population=2), algorithm="LN_BOBYQA")
    opt.setup(problem, seed=0)
    batch = opt.ask()
    with pytest.raises(RuntimeError, match="asked points"):
        opt.tell(batch + 0.1, np.zeros(2))
    opt.close()


# -- convergence before any creature --------------------------------------------------------------------------
def _config(name: str):
    if name == "cmaes":
        return CMAESConfig(generations=10**6)
    return NLoptConfig(population=4, generations=10**6)


@pytest.mark.parametrize("function", ["sphere", "rosenbrock"])
@pytest.mark.parametrize("name", CONTINUOUS)
def test_improves_on_sphere_and_rosenbrock(name, function):
    """1500 rollouts improve the first batch's best ≥ 20×; local methods reach sphere < 1e-6, Rosenbrock < 1."""
    problem = SmoothFunctionProblem(function, 4)
    opt = make_optimizer(name, _config(name))
    result = run(problem, opt, seed=0, budget_rollouts=1500)
    getattr(opt, "close", lambda: None)()
    first, final = -result.trace[0].best, -result.best_fitness
    # the run loop's budget check counts one rollout per candidate: LD_* overshoot by a batch's backward passes
    assert result.rollouts <= 1500 + (4 if getattr(opt, "needs_gradient", False) else 0)
    assert final <= 0.05 * first, f"{name} on {function}: {first} -> {final}"
    if name in LOCAL:
        assert final < (1e-6 if function == "sphere" else 1.0), f"{name} on {function}: {final}"


# -- lockstep batching, termination, restarts ---------------------------------------------------------------
@pytest.mark.parametrize("algorithm", ["LN_BOBYQA", "GN_CRS2_LM", "GN_DIRECT_L"])
def test_lockstep_evaluates_one_full_batch_per_round(algorithm):
    """Every round is one evaluate() call with one point per instance, restarts keeping the batch full."""
    problem = CountingProblem("rosenbrock", 5)
    opt = NLoptOptimizer(NLoptConfig(population=6, maxeval=30), algorithm=algorithm)
    result = run(problem, opt, seed=0, budget_rollouts=600)
    assert problem.batches == [6] * len(result.trace) == [6] * 100
    assert len(opt.outcomes) >= 6 * (100 // 30) and all(o.reason == "MAXEVAL_REACHED" for o in opt.outcomes)
    assert all(o.evaluations == 30 for o in opt.outcomes)
    opt.close()


def test_sequential_fallback_runs_one_point_at_a_time():
    """lockstep=False: batches of one; without restart, `population` instances run one after another."""
    problem = CountingProblem("sphere", 3)
    opt = NLoptOptimizer(NLoptConfig(population=3, maxeval=10, restart=False, lockstep=False), algorithm="LN_SBPLX")
    result = run(problem, opt, seed=0)
    assert set(problem.batches) == {1} and result.status is Status.OPTIMIZER_DONE
    assert [o.start for o in opt.outcomes] == [0, 1, 2] and sum(o.evaluations for o in opt.outcomes) == 30


def test_without_restart_the_batch_shrinks_and_the_run_ends():
    """restart=False: ended instances leave the batch; the optimizer is done when the last one ends."""
    problem = CountingProblem("sphere", 3)
    opt = NLoptOptimizer(NLoptConfig(population=4, restart=False, xtol_rel=1e-3), algorithm="LN_BOBYQA")
    result = run(problem, opt, seed=0)
    assert result.status is Status.OPTIMIZER_DONE and "every NLopt instance ended" in result.message
    assert problem.batches[0] == 4 and problem.batches == sorted(problem.batches, reverse=True)
    assert len(opt.outcomes) == 4


def test_close_ends_every_thread():
    """close() ends the NLopt threads of a run cut short by its budget, promptly."""
    opt = NLoptOptimizer(NLoptConfig(population=5), algorithm="LN_NEWUOA_BOUND")
    run(FunctionProblem("sphere", 5), opt, seed=0, budget_rollouts=300)
    threads = [inst.thread for inst in opt._slots]
    assert len(threads) == 5 and all(t.is_alive() for t in threads)
    opt.close()
    assert not any(t.is_alive() for t in threads) and opt.next_batch_size == 0


# -- exceptions and NaN, with a scripted stand-in for NLopt ------------------------------------------------------
class _ScriptedOpt:
    """Stands in for ``nlopt.opt``: evaluates ``evaluations`` points, records the values, then ends as scripted."""

    script: ClassVar[list] = []
    values: ClassVar[list] = []

    def __init__(self, algorithm, dimension) -> None:
        self.dimension = dimension

    def __getattr__(self, name):
        return lambda *args: None  # set_lower_bounds & co.

    def set_max_objective(self, f) -> None:
        self.f = f

    def get_force_stop(self) -> int:
        return 0

    def last_optimize_result(self) -> int:
        return nlopt.MAXEVAL_REACHED

    def optimize(self, x0):
        evaluations, ending = _ScriptedOpt.script.pop(0) if _ScriptedOpt.script else (3, None)
        x = np.array(x0, dtype=float)
        for k in range(evaluations):
            _ScriptedOpt.values.append(self.f(x * (0.5 + 0.1 * k), np.zeros(0)))
        if ending is not None:
            raise ending
        return x


class _FakeNlopt:
    opt = _ScriptedOpt
    RoundoffLimited, ForcedStop, runtime_error = nlopt.RoundoffLimited, nlopt.ForcedStop, nlopt.runtime_error
    MAXEVAL_REACHED = nlopt.MAXEVAL_REACHED
    LN_BOBYQA = nlopt.LN_BOBYQA

    @staticmethod
    def srand(seed) -> None:
        pass


@pytest.fixture
def scripted(monkeypatch):
    monkeypatch.setattr(nl, "_import_nlopt", lambda: _FakeNlopt)
    _ScriptedOpt.script, _ScriptedOpt.values = [], []
    return _ScriptedOpt


def test_nlopt_exceptions_keep_the_best_point_and_restart(scripted):
    """RoundoffLimited, ForcedStop, runtime_error or a bug end one instance each; the best survives, slots restart."""
    scripted.script = [(2, nlopt.RoundoffLimited()), (4, nlopt.ForcedStop()), (1, nlopt.runtime_error("boom")),
                       (3, ZeroDivisionError("bug"))]
    problem = CountingProblem("sphere", 2)
    opt = NLoptOptimizer(NLoptConfig(population=4), algorithm="LN_BOBYQA")
    fitness_seen = []
    result = run(problem, opt, seed=0, budget_rollouts=40,
                 callbacks=[lambda p: fitness_seen.extend(p.optimizer.population_fitness())])
    reasons = [o.reason for o in opt.outcomes]
    assert reasons[:4] == ["runtime_error: boom", "RoundoffLimited", "ZeroDivisionError: bug", "ForcedStop"]
    assert result.best_fitness == max(fitness_seen)
    assert problem.batches == [4] * 10


def test_nan_fitness_becomes_a_finite_penalty(scripted):
    """NaN is told to NLopt as a finite value below the worst finite fitness seen; it is never the best."""
    batches = []

    def sphere_nan_right(x):
        f = np.where(x[:, 0] > 0, np.nan, np.sum(x**2, axis=1))
        batches.append(-f)
        return f

    problem = FunctionProblem(sphere_nan_right, 2, lower=-1, upper=1)
    opt = NLoptOptimizer(NLoptConfig(population=4), algorithm="LN_BOBYQA")
    result = run(problem, opt, seed=3, budget_rollouts=24)
    told = np.array(scripted.values)
    assert np.all(np.isfinite(told)) and told.size == 24
    worst = math.inf
    for k, fitness in enumerate(batches):
        worst = min(worst, np.nanmin(fitness, initial=math.inf))
        for j, f in enumerate(fitness):
            assert told[4 * k + j] == f if np.isfinite(f) else told[4 * k + j] < worst
    assert math.isfinite(result.best_fitness) and result.best_genome[0] <= 0
    assert np.isnan(np.concatenate(batches)).any()


def test_ended_before_first_point_leaves_the_slot_empty(scripted):
    """An instance that fails before evaluating is not restarted in a loop: its slot stays empty."""
    scripted.script = [(0, nlopt.runtime_error("invalid")), (3, None)]
    opt = NLoptOptimizer(NLoptConfig(population=2), algorithm="LN_BOBYQA")
    opt.setup(FunctionProblem("sphere", 2), seed=0)
    assert opt.next_batch_size == 1 and opt.outcomes[0].reason == "runtime_error: invalid"


# -- CMA-ES specifics, registry ----------------------------------------------------------------------------------
def test_cmaes_ipop_restart_grows_the_population():
    """A converged CMA-ES restarts with twice the population (IPOP)."""
    problem = FunctionProblem("sphere", 2)
    opt = CMAES(CMAESConfig(population=4, generations=10**6))
    run(problem, opt, seed=0, budget_rollouts=3000)
    assert opt.restarts >= 1 and opt.next_batch_size >= 8


def test_minimisation_values_rank_non_finite_last():
    """NaN and ±inf fitness become values just worse than the worst finite one."""
    v = minimisation_values(np.array([1.0, np.nan, -2.0, -np.inf]))
    assert v[0] == -1.0 and v[2] == 2.0 and v[1] == v[3] > 2.0


def test_registry_names_every_algorithm():
    """make_optimizer builds every nlopt:<ALGORITHM> and cmaes; a mismatched config algorithm is a ValueError."""
    for a in ALGORITHMS:
        assert make_optimizer(nl.PREFIX + a).name == nl.PREFIX + a and OPTIMIZERS[nl.PREFIX + a][0] is NLoptConfig
    assert isinstance(make_optimizer("cmaes"), CMAES)
    with pytest.raises(ValueError, match="LN_BOBYQA"):
        make_optimizer("nlopt:LN_BOBYQA", NLoptConfig(algorithm="LN_SBPLX"))
    with pytest.raises(ValueError, match="nlopt:LN_BOBYQA"):
        make_optimizer("nlopt:LN_PRAXIS")
    with pytest.raises(ValueError, match="population"):
        NLoptConfig(population=0)


def test_direct_multistarts_depend_on_the_seed():
    """DIRECT ignores x0: its instances tile the box along seed-chosen coordinates, so seeds differ."""
    traces = [_trace(run(FunctionProblem("rosenbrock", 4), NLoptOptimizer(NLoptConfig(population=4),
                                                                          algorithm="GN_DIRECT_L"),
                         seed=s, budget_rollouts=200)) for s in (0, 0, 1)]
    assert traces[0] == traces[1] != traces[2]


# -- CMA-ES restarts on a stalled best ----------------------------------------------------------------------------
def _plateau(x: np.ndarray) -> np.ndarray:
    """A rough plateau: every batch's values differ (so ``cmaes``'s flat-history test never fires) by far less
    than the stagnation tolerance, and nothing can be gained past 1e-3."""
    return 1e-3 * np.abs(np.sin(37.0 * x)).mean(axis=1)


def test_a_stalled_search_restarts_with_twice_the_population():
    """With stagnation 5 the search restarts once its best has not risen by the tolerance in 5 generations, each
    time with twice the population (IPOP); with 0 (the legacy setting) the same run never restarts."""
    problem = CountingProblem(_plateau, 4, lower=0.0, upper=1.0)
    opt = CMAES(CMAESConfig(population=6, generations=30, stagnation=5, stagnation_tolerance=0.01))
    run(problem, opt, seed=0)
    assert opt.restarts >= 2
    assert problem.batches[:6] == [6] * 6 and problem.batches[6] == 12  # generations 0-5, then the restart
    assert sorted(set(problem.batches)) == [6 * 2**k for k in range(opt.restarts + 1)]
    legacy = CMAES(CMAESConfig(population=6, generations=30))
    run(CountingProblem(_plateau, 4, lower=0.0, upper=1.0), legacy, seed=0)
    assert legacy.restarts == 0


def test_progress_above_the_tolerance_keeps_the_search_going():
    """On the sphere the best keeps rising by more than the tolerance: no restart in 30 generations."""
    opt = CMAES(CMAESConfig(population=8, generations=30, stagnation=5, stagnation_tolerance=1e-9))
    run(SmoothFunctionProblem("sphere", 4), opt, seed=0)
    assert opt.restarts == 0


def test_a_restarted_search_resumes_exactly():
    """A checkpoint taken after a stagnation restart resumes to the uninterrupted run's trace (the restart state
    is rebuilt from the tell log)."""
    config = CMAESConfig(population=6, generations=24, stagnation=4, stagnation_tolerance=0.01)
    whole = run(FunctionProblem(_plateau, 3, lower=0.0, upper=1.0), CMAES(config), seed=3)
    stopped: list[RunCheckpoint] = []

    def stop_at_15(progress):
        if progress.record.iteration == 15:
            stopped.append(progress.checkpoint())
            return True
        return None

    run(FunctionProblem(_plateau, 3, lower=0.0, upper=1.0), CMAES(config), seed=3, callbacks=[stop_at_15])
    checkpoint = RunCheckpoint.from_dict(json.loads(json.dumps(stopped[0].to_dict())))
    opt = CMAES(config)
    resumed = run(FunctionProblem(_plateau, 3, lower=0.0, upper=1.0), opt, seed=3, resume=checkpoint)
    assert opt.restarts >= 1 and _trace(resumed) == _trace(whole)


@pytest.mark.parametrize(("field", "value"), [("stagnation", -1), ("stagnation", 2.5), ("stagnation", True),
                                              ("stagnation_tolerance", -0.1), ("stagnation_tolerance", math.inf)])
def test_bad_stagnation_settings_are_named(field, value):
    with pytest.raises(ValueError, match=f"CMAESConfig.{field}"):
        CMAESConfig(**{field: value})
