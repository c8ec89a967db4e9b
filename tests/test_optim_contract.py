"""The ask/tell contract every optimizer keeps: shapes, tell validation, NaN never best, same seed → same trace,
checkpoints that resume exactly. New optimizers join by adding a case to ``CASES``.

The problems here are cheap stand-ins (no simulation), one per genome kind.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from crawlies.optim import FunctionProblem, GAConfig, GeneticAlgorithm, Problem, Status, run
from crawlies.optim.cmaes_opt import CMAES, CMAESConfig
from crawlies.optim.genomes import OpcodeConfig, OpcodeProgram, TreeConfig, TreeProgram
from crawlies.optim.gradient import GradientConfig, GradientOptimizer
from crawlies.optim.nlopt_opt import GLOBAL_ALGORITHMS, LOCAL_ALGORITHMS, NLoptConfig, NLoptOptimizer
from crawlies.optim.problem import _random_bounded_tree


class OpcodeToyProblem(Problem):
    """Op-code genomes scored by how close their mean magnitude is to 0.7 (no simulation)."""

    genome_kind = "opcodes"

    def __init__(self) -> None:
        super().__init__()
        self.opcodes = OpcodeConfig(min_ops=2, max_ops=8)
        self.actuator_count, self.claw_count = 3, 1

    def random_genome(self, rng):
        return OpcodeProgram.random(rng, self.actuator_count, self.claw_count, self.opcodes)

    def _score(self, genomes):
        f = [-abs(np.mean([op.magnitude for op in g.ops]) - 0.7) for g in genomes]
        return np.array(f), {"length": np.array([len(g.ops) for g in genomes], dtype=float)}


class TreeToyProblem(Problem):
    """Tree genomes scored by how close channel 0 at time 1 comes to 0.5 (no simulation)."""

    genome_kind = "trees"

    def __init__(self) -> None:
        super().__init__()
        self.trees = TreeConfig(max_depth=5, max_size=25, init_depth=3)

    def random_genome(self, rng):
        return TreeProgram(tuple(_random_bounded_tree(rng, self.trees) for _ in range(2)))

    def _score(self, genomes):
        sensors = {"time": 1.0, "length": 1.0, "contact": 0.0, "height": 0.0, "tilt": 0.0}
        values = np.array([g.trees[0].evaluate(sensors) for g in genomes])
        return -np.abs(np.nan_to_num(values, nan=1e9) - 0.5), {}


PROBLEMS = {
    "vector": lambda: FunctionProblem("sphere", 4),
    "opcodes": OpcodeToyProblem,
    "trees": TreeToyProblem,
}
#: (id, optimizer factory, genome kinds it supports). Add new optimizers here.
CASES = [
    ("ga-generational-tournament", lambda: GeneticAlgorithm(GAConfig(population=10, generations=4)), PROBLEMS),
    (
        "ga-steady-roulette",
        lambda: GeneticAlgorithm(GAConfig(population=10, generations=4, steady_state=True, selection="roulette")),
        PROBLEMS,
    ),
    ("ga-rank-no-elite", lambda: GeneticAlgorithm(GAConfig(population=9, generations=4, elite_count=0,
                                                           selection="rank")), PROBLEMS),
    ("cmaes-ipop", lambda: CMAES(CMAESConfig(population=6, generations=5)), ("vector",)),
    ("cmaes-center-no-restart", lambda: CMAES(CMAESConfig(generations=5, initial_mean="center", restart="none")),
     ("vector",)),
    # maxeval=4: every instance ends and restarts within the run (the DIRECT family's seed enters there).
    *[(f"nlopt-{a}", lambda a=a: NLoptOptimizer(NLoptConfig(algorithm=a, population=3, generations=6, maxeval=4)),
       ("vector",)) for a in LOCAL_ALGORITHMS + GLOBAL_ALGORITHMS],
    ("nlopt-sequential", lambda: NLoptOptimizer(NLoptConfig(algorithm="LN_BOBYQA", population=2, generations=12,
                                                            maxeval=5, lockstep=False)), ("vector",)),
    # No gradient on these problems: grad falls back to central finite differences.
    ("grad-adam", lambda: GradientOptimizer(GradientConfig(starts=3, iterations=4)), ("vector",)),
    ("grad-ascent", lambda: GradientOptimizer(GradientConfig(starts=2, iterations=4, method="ascent",
                                                             accept_only_improvements=False)), ("vector",)),
]
PAIRS = [pytest.param((make, kind), id=f"{name}-{kind}") for name, make, kinds in CASES for kind in kinds]


@pytest.fixture(params=PAIRS)
def pair(request):
    make_optimizer, kind = request.param
    return make_optimizer, PROBLEMS[kind]


def _trace_values(result):
    return [(r.iteration, r.best, r.median, r.mean, r.std, r.rollouts, dict(r.best_metrics)) for r in result.trace]


def test_ask_returns_the_announced_batch(pair):
    """ask() returns next_batch_size candidates: a (batch, dim) array in the box for vectors, else a list."""
    make, make_problem = pair
    problem, opt = make_problem(), make()
    opt.setup(problem, seed=0)
    for _ in range(3):
        n = opt.next_batch_size
        batch = opt.ask()
        assert len(batch) == n
        if problem.genome_kind == "vector":
            assert isinstance(batch, np.ndarray) and batch.shape == (n, problem.dimension)
            assert np.all(batch >= problem.lower) and np.all(batch <= problem.upper)
        else:
            assert isinstance(batch, list)
        opt.tell(batch, problem.evaluate(batch))


@pytest.mark.parametrize(("make", "kinds"), [pytest.param(make, tuple(kinds), id=name) for name, make, kinds in CASES])
def test_genome_kinds_are_declared_and_every_other_kind_is_refused(make, kinds):
    """``genome_kinds`` names exactly the kinds an optimizer runs on (what ``crawlies evolve`` checks a
    controller against up front); setup and load_state_dict refuse a problem of any other."""
    opt = make()
    assert set(opt.genome_kinds) == set(kinds)
    for kind in set(PROBLEMS) - set(kinds):
        with pytest.raises(ValueError, match=rf"problem genome kind: expected .*, got {kind!r}"):
            opt.setup(PROBLEMS[kind](), seed=0)
        with pytest.raises(ValueError, match=rf"problem genome kind: expected .*, got {kind!r}"):
            make().load_state_dict(PROBLEMS[kind](), {"name": opt.name})


def test_tell_before_ask_is_a_runtime_error(pair):
    """tell() without a pending ask() raises RuntimeError naming ask."""
    make, make_problem = pair
    problem, opt = make_problem(), make()
    opt.setup(problem, seed=0)
    with pytest.raises(RuntimeError, match="ask"):
        opt.tell([problem.random_genome(np.random.default_rng(0))], np.zeros(1))


def test_wrong_batch_size_names_expected_and_actual(pair):
    """tell() with too few fitness values or candidates raises RuntimeError naming both sizes."""
    make, make_problem = pair
    problem, opt = make_problem(), make()
    opt.setup(problem, seed=0)
    batch = opt.ask()
    n = len(batch)
    with pytest.raises(RuntimeError, match=rf"expected shape \({n},\).*got \({n - 1},\)"):
        opt.tell(batch, np.zeros(n - 1))
    with pytest.raises(RuntimeError, match=rf"expected {n} .*got {n - 1}"):
        opt.tell(batch[:-1], np.zeros(n))
    opt.tell(batch, problem.evaluate(batch))  # the batch is still pending after a rejected tell


def test_ask_twice_is_a_runtime_error(pair):
    """A second ask() before tell() raises RuntimeError naming the pending batch."""
    make, make_problem = pair
    problem, opt = make_problem(), make()
    opt.setup(problem, seed=0)
    batch = opt.ask()
    with pytest.raises(RuntimeError, match=f"pending batch of {len(batch)}"):
        opt.ask()


def test_nan_is_never_best(pair):
    """NaN fitness never becomes best, even against a very poor finite value, nor in the trace."""
    make, make_problem = pair
    problem, opt = make_problem(), make()
    opt.setup(problem, seed=0)
    batch = opt.ask()
    f = np.full(len(batch), np.nan)
    f[len(batch) // 2] = -1e9
    opt.tell(batch, f)
    assert opt.best_fitness == -1e9
    expected = batch[len(batch) // 2]
    if problem.genome_kind == "vector":
        np.testing.assert_array_equal(opt.best_genome, expected)
    else:
        assert opt.best_genome == expected
    batch = opt.ask()
    opt.tell(batch, np.full(len(batch), np.nan))
    assert opt.best_fitness == -1e9


def test_all_nan_run_has_no_best_and_finite_bookkeeping(pair):
    """A problem returning only NaN ends with no best genome and a best of -inf, never NaN."""
    make, make_problem = pair
    problem = make_problem()
    problem._score = lambda genomes: (np.full(len(genomes), np.nan), {})
    result = run(problem, make(), seed=0)
    assert result.best_genome is None and result.best_fitness == -math.inf
    assert all(r.best == -math.inf for r in result.trace)


def test_same_seed_same_trace(pair):
    """Two runs with one seed give identical traces and best genomes; another seed differs."""
    make, make_problem = pair
    a = run(make_problem(), make(), seed=7)
    b = run(make_problem(), make(), seed=7)
    c = run(make_problem(), make(), seed=8)
    assert _trace_values(a) == _trace_values(b)
    assert json.dumps(make_problem().genome_to_json(a.best_genome)) == json.dumps(
        make_problem().genome_to_json(b.best_genome)
    )
    assert _trace_values(a) != _trace_values(c)
    assert a.status is Status.OPTIMIZER_DONE


def test_checkpoint_through_json_resumes_exactly(pair):
    """A checkpoint taken mid-run, sent through JSON and resumed in a fresh optimizer ends like the full run."""
    make, make_problem = pair
    full = run(make_problem(), make(), seed=3)
    saved = {}

    def stop_after_two(progress):
        if progress.record.iteration == 2:
            saved["checkpoint"] = json.loads(json.dumps(progress.checkpoint().to_dict()))
            return True
        return None

    part = run(make_problem(), make(), seed=3, callbacks=[stop_after_two])
    assert part.status is Status.STOPPED_BY_CALLBACK and len(part.trace) == 3
    from crawlies.optim import RunCheckpoint

    resumed = run(make_problem(), make(), resume=RunCheckpoint.from_dict(saved["checkpoint"]))
    assert _trace_values(resumed) == _trace_values(full)
    assert resumed.best_fitness == full.best_fitness


def test_a_checkpoint_is_a_snapshot_the_run_does_not_change_afterwards(pair):
    """A checkpoint's dict shares no container with the optimizer: the run writes it on another thread while
    the next iterations go on, so what it holds must stay what it was when it was taken."""
    make, make_problem = pair
    kept = {}

    def keep_first(progress):
        if progress.record.iteration == 1:
            kept["dict"] = progress.checkpoint().to_dict()
            kept["json"] = json.dumps(kept["dict"], sort_keys=True)

    run(make_problem(), make(), seed=3, callbacks=[keep_first])
    assert json.dumps(kept["dict"], sort_keys=True) == kept["json"]


def test_budget_stops_before_exceeding(pair):
    """With a rollout budget, the run stops before a batch that would exceed it."""
    make, make_problem = pair
    budget = 25
    result = run(make_problem(), make(), seed=0, budget_rollouts=budget)
    assert result.rollouts <= budget
    assert result.status in (Status.BUDGET_EXHAUSTED, Status.OPTIMIZER_DONE)
    with pytest.raises(ValueError, match="budget_rollouts"):
        run(make_problem(), make(), seed=0, budget_rollouts=0)


def test_grad_of_wrong_shape_is_a_runtime_error(pair):
    """tell() with a gradient whose shape is not (batch, dimension) raises RuntimeError."""
    make, make_problem = pair
    problem, opt = make_problem(), make()
    opt.setup(problem, seed=0)
    batch = opt.ask()
    with pytest.raises(RuntimeError, match="grad"):
        opt.tell(batch, problem.evaluate(batch), grad=np.zeros((len(batch), 99)))


class _Cycle:
    """A reference cycle only the cyclic collector can free."""

    def __init__(self) -> None:
        self.me = self


def test_run_collects_cyclic_garbage_between_iterations_and_restores_the_collector():
    """During run() the automatic collector is held and each iteration's cyclic garbage is collected at its
    end; afterwards the collector is as it was (on, or left off by the caller), also when a callback raises."""
    import gc
    import weakref

    refs: list[weakref.ref] = []
    seen: list[tuple[bool, int]] = []

    def sphere(x):
        seen.append((gc.isenabled(), sum(r() is not None for r in refs)))  # earlier iterations' cycles alive
        refs.append(weakref.ref(_Cycle()))  # garbage at once, but only a collection frees it
        return (x**2).sum(axis=1)

    assert gc.isenabled()
    run(FunctionProblem(sphere, 2), GeneticAlgorithm(GAConfig(population=6, generations=12)), seed=0)
    assert gc.isenabled()
    assert all(not enabled for enabled, _ in seen)  # held inside the loop
    assert all(alive == 0 for _, alive in seen)  # every earlier iteration's cycle was freed before the next
    assert len(seen) == 13

    def boom(progress):
        raise RuntimeError("callback failed")

    with pytest.raises(RuntimeError, match="callback failed"):
        run(FunctionProblem("sphere", 2), GeneticAlgorithm(GAConfig(population=4, generations=3)), seed=0,
            callbacks=[boom])
    assert gc.isenabled()

    gc.disable()
    try:
        refs.clear()
        seen.clear()
        run(FunctionProblem(sphere, 2), GeneticAlgorithm(GAConfig(population=4, generations=3)), seed=0)
        assert not gc.isenabled()  # the caller's choice stands ...
        assert seen[-1][1] == 3  # ... and the run does not collect behind its back
    finally:
        gc.enable()
        gc.collect()
