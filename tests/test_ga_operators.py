"""GA operators keep their genomes' invariants; selection behaves; the GA converges on test functions.

What each operator does exactly (the cuts, slots, nodes and noise it draws) is checked in test_operator_semantics.py.
"""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crawlies.optim import FunctionProblem, GAConfig, GeneticAlgorithm, run
from crawlies.optim import operators as ops
from crawlies.optim.base import make_rng, rng_from_state, rng_state
from crawlies.optim.genomes import OPERATORS, OpcodeConfig, OpcodeProgram, TreeConfig, TreeProgram
from crawlies.optim.problem import _random_bounded_tree

FAST = settings(max_examples=60, deadline=None)
seeds = st.integers(0, 2**32 - 1)
opcode_configs = st.builds(
    lambda lo, extra, dmin, dspan: OpcodeConfig(min_ops=lo, max_ops=lo + extra, min_duration=dmin,
                                                max_duration=dmin + dspan),
    st.integers(1, 6), st.integers(0, 10), st.floats(0.01, 0.3), st.floats(0.0, 1.0),
)
channel_counts = st.tuples(st.integers(0, 5), st.integers(0, 3)).filter(lambda c: c[0] + c[1] > 0)
tree_configs = st.builds(
    lambda depth, init, size: TreeConfig(max_depth=depth, init_depth=min(init, depth), max_size=size,
                                         stack_size=depth + 2),
    st.integers(2, 7), st.integers(1, 5), st.integers(3, 50),
)


def _valid_opcodes(p: OpcodeProgram, actuators: int, claws: int, config: OpcodeConfig) -> None:
    p.validate(actuators, claws, config)
    for op in p.ops:
        assert ops.op_is_valid(op, actuators, claws)
        assert config.min_duration <= op.duration <= config.max_duration


def _random_program(rng, actuators, claws, config):
    return OpcodeProgram.random(rng, actuators, claws, config)


@FAST
@given(seeds, opcode_configs, channel_counts)
def test_one_point_crossover_keeps_lengths_and_material(seed, config, channels):
    """One-point crossover keeps both children within [min_ops, max_ops] and only recombines parent ops."""
    rng = np.random.default_rng(seed)
    a, b = (_random_program(rng, *channels, config) for _ in range(2))
    c1, c2 = ops.one_point_crossover(a, b, rng, config)
    for c in (c1, c2):
        _valid_opcodes(c, *channels, config)
    assert Counter(c1.ops + c2.ops) == Counter(a.ops + b.ops)


def test_crossover_cuts_are_the_cuts_that_admit_a_partner_cut():
    """The closed-form range of first-parent cuts equals, for every small case, the cuts i for which some cut
    j of the second parent keeps both children within bounds (found by trying every pair)."""
    for lo in range(1, 7):
        for hi in range(lo, 9):
            for la in range(0, 11):
                for lb in range(0, 11):
                    fits = [i for i in range(la + 1)
                            if any(lo <= i + lb - j <= hi and lo <= j + la - i <= hi for j in range(lb + 1))]
                    cuts = ops.crossover_cuts(la, lb, lo, hi)
                    assert (list(range(cuts[0], cuts[1] + 1)) if cuts else []) == fits, (la, lb, lo, hi)
                    for i in fits:
                        j_lo, j_hi = ops.crossover_partner_cuts(i, la, lb, lo, hi)
                        assert list(range(j_lo, j_hi + 1)) == [
                            j for j in range(lb + 1) if lo <= i + lb - j <= hi and lo <= j + la - i <= hi]


@FAST
@given(seeds, opcode_configs, channel_counts)
def test_opcode_mutations_keep_programs_valid(seed, config, channels):
    """Replacement, perturbation, insertion and deletion keep lengths, targets, magnitudes and durations valid."""
    rng = np.random.default_rng(seed)
    p = _random_program(rng, *channels, config)
    for _ in range(20):
        which = int(rng.integers(4))
        if which == 0:
            p = ops.replace_op(p, rng, *channels, config)
        elif which == 1:
            p = ops.perturb_op(p, rng, config, sigma=0.5)
        elif which == 2:
            p = ops.insert_op(p, rng, *channels, config)
        else:
            p = ops.delete_op(p, rng, config)
        _valid_opcodes(p, *channels, config)


def test_insert_and_delete_respect_length_bounds_at_the_limits():
    """Insertion at max_ops and deletion at min_ops leave the program unchanged; otherwise length moves by one."""
    config = OpcodeConfig(min_ops=2, max_ops=3)
    rng = np.random.default_rng(0)
    p = OpcodeProgram.random(rng, 2, 0, OpcodeConfig(min_ops=3, max_ops=3))
    assert ops.insert_op(p, rng, 2, 0, config) == p
    shorter = ops.delete_op(p, rng, config)
    assert len(shorter.ops) == 2 and ops.delete_op(shorter, rng, config) == shorter
    assert len(ops.insert_op(shorter, rng, 2, 0, config).ops) == 3


def _trees(rng, config, count=2):
    return TreeProgram(tuple(_random_bounded_tree(rng, config) for _ in range(count)))


@FAST
@given(seeds, tree_configs)
def test_subtree_crossover_respects_depth_and_size(seed, config):
    """Subtree crossover children stay within max_depth and max_size, and conserve the parents' total size."""
    rng = np.random.default_rng(seed)
    a, b = _trees(rng, config), _trees(rng, config)
    c1, c2 = ops.tree_crossover(a, b, rng, config, tries=4)
    for c in (c1, c2):
        c.validate(2, config)
    assert sum(t.size() for t in c1.trees + c2.trees) == sum(t.size() for t in a.trees + b.trees)


@FAST
@given(seeds, tree_configs)
def test_tree_mutations_respect_limits(seed, config):
    """Point and subtree mutation keep every tree within limits; point mutation keeps size and depth."""
    rng = np.random.default_rng(seed)
    tree = _random_bounded_tree(rng, config)
    for _ in range(10):
        pointed = ops.point_mutation(tree, rng, sigma=0.2)
        assert (pointed.size(), pointed.depth()) == (tree.size(), tree.depth())
        tree = ops.subtree_mutation(pointed, rng, config)
        assert tree.depth() <= config.max_depth and tree.size() <= config.max_size
        for _, node in ops.tree_nodes(tree):
            if node.children:
                assert OPERATORS[node.op][1] == len(node.children)


@FAST
@given(seeds)
def test_replace_subtree_at_every_path_with_itself_is_identity(seed):
    """tree_nodes paths address the right subtrees: putting each back where it came from changes nothing."""
    rng = np.random.default_rng(seed)
    tree = _random_bounded_tree(rng, TreeConfig())
    for path, node in ops.tree_nodes(tree):
        assert ops.replace_subtree(tree, path, node) == tree
    assert len(ops.tree_nodes(tree)) == tree.size()


def test_subtree_crossover_keeps_parents_when_a_swap_does_not_fit():
    """With one try, a crossover whose swap breaks the limits returns the very parents; others swap."""
    config = TreeConfig(max_depth=4, max_size=12, init_depth=4, stack_size=6)
    outcomes = Counter()
    for seed in range(200):
        rng = np.random.default_rng(seed)
        a, b = _random_bounded_tree(rng, config), _random_bounded_tree(rng, config)
        c1, c2 = ops.subtree_crossover(a, b, rng, config, tries=1)
        kept = c1 is a and c2 is b
        outcomes[kept] += 1
        for c in (c1, c2):
            assert c.depth() <= config.max_depth and c.size() <= config.max_size
    assert outcomes[True] > 0 and outcomes[False] > 0


@FAST
@given(seeds, st.integers(1, 12), st.floats(0.0, 2.0))
def test_vector_operators_stay_in_the_box(seed, dim, alpha):
    """BLX-α crossover and Gaussian mutation never leave the genome box."""
    rng = np.random.default_rng(seed)
    lower, upper = -rng.random(dim), rng.random(dim) + 0.1
    a, b = lower + rng.random(dim) * (upper - lower), lower + rng.random(dim) * (upper - lower)
    for child in (*ops.blend_crossover(a, b, rng, alpha=alpha, lower=lower, upper=upper),
                  ops.gaussian_mutation(a, rng, sigma=1.0, lower=lower, upper=upper)):
        assert child.shape == (dim,) and np.all(child >= lower) and np.all(child <= upper)


def test_blend_crossover_without_alpha_stays_between_parents():
    """With α = 0 every BLX gene lies between the parents' genes."""
    rng = np.random.default_rng(0)
    a, b = rng.random(50), rng.random(50)
    for child in ops.blend_crossover(a, b, rng, alpha=0.0, lower=np.zeros(50), upper=np.ones(50)):
        assert np.all(child >= np.minimum(a, b)) and np.all(child <= np.maximum(a, b))


@pytest.mark.parametrize("method", ops.SELECTIONS)
def test_selection_prefers_fitter_and_skips_nan(method):
    """Every selection picks the best more often than the worst, works with negative fitness, and
    never picks NaN (roulette and rank give it no or the lowest share; a tournament only when all are NaN)."""
    fitness = np.array([-50.0, -10.0, np.nan, -1.0, -30.0])
    picks = ops.select(fitness, 4000, np.random.default_rng(0), method, tournament_size=2)
    counts = np.bincount(picks, minlength=5)
    assert counts[3] > counts[1] > counts[0]
    if method == "roulette":
        assert counts[2] == 0
    else:
        assert counts[2] <= counts[0]


def test_tournament_picks_each_rows_first_best_as_numpy_argmax_does():
    """Tournament selection equals the NumPy formulation over the same draws (ties and -inf included): each
    row of a (count, size) draw keeps its first best contestant."""
    fitness = np.array([3.0, 1.0, 3.0, -np.inf, np.nan, 2.0, 3.0, 0.0])
    for seed in range(20):
        for count, size in ((2, 3), (5, 2), (1, 7)):
            got = ops.select(fitness, count, np.random.default_rng(seed), "tournament", tournament_size=size)
            draws = np.random.default_rng(seed).integers(len(fitness), size=(count, size))
            f = np.where(np.isnan(fitness), -np.inf, fitness)
            assert got.tolist() == draws[np.arange(count), np.argmax(f[draws], axis=1)].tolist()


def test_rank_selection_probabilities_follow_linear_ranking():
    """Rank selection with pressure s gives the best ≈ s / n and the worst ≈ (2 − s) / n of the picks."""
    n, s = 5, 1.8
    picks = ops.select(np.arange(n, dtype=float), 100_000, np.random.default_rng(1), "rank", rank_pressure=s)
    share = np.bincount(picks, minlength=n) / picks.size
    np.testing.assert_allclose(share[[0, -1]], [(2 - s) / n, s / n], atol=0.01)


def test_unknown_selection_is_rejected():
    """An unknown selection name raises ValueError naming the allowed ones."""
    with pytest.raises(ValueError, match="tournament"):
        ops.select(np.zeros(3), 1, np.random.default_rng(0), "lottery")
    with pytest.raises(ValueError, match=r"GAConfig.selection: expected one of .*got 'lottery'"):
        GAConfig(selection="lottery")


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("population", 1, "an integer >= 2"),
        ("elite_count", 8, "fewer than population"),
        ("crossover_rate", 1.5, r"\[0.0, 1.0\]"),
        ("replacement_fraction", 0.0, r"\(0, 1\]"),
        ("opcode_mutation_weights", (1.0, 1.0), "4 weights"),
    ],
)
def test_ga_config_errors_name_field_expected_and_actual(field, value, expected):
    """Invalid GAConfig values raise ValueError naming the field, what was expected and what was given."""
    with pytest.raises(ValueError, match=rf"GAConfig\.{field}: expected .*{expected}") as info:
        GAConfig(**{"population": 8, field: value})
    assert f"got {value!r}" in str(info.value)


def test_rng_state_is_json_and_restores_the_stream():
    """The generator state survives JSON and continues the same random stream."""
    rng = make_rng(42)
    rng.random(17)
    restored = rng_from_state(json.loads(json.dumps(rng_state(rng))))
    np.testing.assert_array_equal(rng.random(10), restored.random(10))
    with pytest.raises(ValueError, match="seed"):
        make_rng(-1)
    with pytest.raises(ValueError, match="bit_generator"):
        rng_from_state({"bit_generator": "MT19937"})


@pytest.mark.parametrize("steady_state", [False, True])
def test_ga_converges_on_sphere(steady_state):
    """The GA brings a 5-D sphere from ~40 at random to below 0.05."""
    problem = FunctionProblem("sphere", 5)
    config = GAConfig(population=40, generations=80 if not steady_state else 300, steady_state=steady_state,
                      mutation_sigma=0.05)
    result = run(problem, GeneticAlgorithm(config), seed=0)
    assert result.trace[0].median < -10.0
    assert result.best_fitness > -0.05


def test_ga_makes_progress_on_rosenbrock():
    """On the 2-D Rosenbrock valley the GA gets within 0.05 of the optimum value."""
    problem = FunctionProblem("rosenbrock", 2, lower=-2.0, upper=2.0)
    result = run(problem, GeneticAlgorithm(GAConfig(population=40, generations=100, mutation_sigma=0.05)), seed=0)
    assert result.best_fitness > -0.05
    assert np.all(np.diff([r.best for r in result.trace]) >= 0)  # elitism: best never drops


@pytest.mark.parametrize("steady_state", [False, True])
def test_ga_populations_stay_valid_over_generations(steady_state):
    """After many GA generations every op-code and tree individual still satisfies its config's limits."""
    from test_optim_contract import OpcodeToyProblem, TreeToyProblem

    config = GAConfig(population=12, generations=25, steady_state=steady_state, mutation_rate=1.0)
    for problem in (OpcodeToyProblem(), TreeToyProblem()):
        ga = GeneticAlgorithm(config)
        run(problem, ga, seed=11)
        assert len(ga.population) == 12 and ga.fitness.shape == (12,)
        for genome in ga.population:
            if problem.genome_kind == "opcodes":
                _valid_opcodes(genome, problem.actuator_count, problem.claw_count, problem.opcodes)
            else:
                genome.validate(2, problem.trees)


def test_retime_scales_every_duration_by_one_factor_within_bounds():
    """A tempo change multiplies all slot durations by one factor (clipped to the bounds), nothing else."""
    rng = np.random.default_rng(5)
    config = OpcodeConfig(min_duration=0.03, max_duration=0.3)
    p = OpcodeProgram.random(rng, 6, 1, config)
    for _ in range(30):
        q = ops.retime(p, rng, config, sigma=0.1)
        assert [(o.kind, o.target, o.magnitude) for o in q.ops] == [(o.kind, o.target, o.magnitude) for o in p.ops]
        ratios = np.array([b.duration / a.duration for a, b in zip(p.ops, q.ops, strict=True)])
        inside = np.array([config.min_duration < b.duration < config.max_duration for b in q.ops])
        if inside.any():
            np.testing.assert_allclose(ratios[inside], ratios[inside][0], rtol=1e-12)
        q.validate(6, 1, config)


@pytest.mark.parametrize("weights", [(1.0, 2.0, 2.0, 2.0, 2.0), (1.0, 2.0, 0.5, 0.5), (3.0, 3.0, 1.0, 1.0, 1.0, 1.0),
                                     (0.1, 0.7, 0.2), (5.0,)])
def test_weighted_index_draws_what_generator_choice_draws(weights):
    """The fast weighted draw returns rng.choice's index for every draw and leaves the stream where it does."""
    from crawlies.optim.genomes import weighted_index

    a, b = np.random.default_rng(11), np.random.default_rng(11)
    w = np.asarray(weights)
    expected = [int(a.choice(len(w), p=w / w.sum())) for _ in range(20000)]
    got = [weighted_index(b, weights) for _ in range(20000)]
    assert got == expected
    assert a.random() == b.random()
    if len(weights) > 1:
        counts = np.bincount(got, minlength=len(w)) / len(got)
        np.testing.assert_allclose(counts, w / w.sum(), atol=0.02)


def _ref_depth(x) -> int:
    return 1 + max(map(_ref_depth, x[1:]), default=0) if isinstance(x, list) else 1


def _ref_size(x) -> int:
    return 1 + sum(map(_ref_size, x[1:])) if isinstance(x, list) else 1


def _ref_postfix(x) -> list:
    from crawlies.optim.genomes import TERMINALS

    if isinstance(x, list):
        return [c for child in x[1:] for c in _ref_postfix(child)] + [(OPERATORS[x[0]][0], 0.0)]
    return [(TERMINALS["const"], x)] if isinstance(x, float) else [(TERMINALS[x], 0.0)]


@FAST
@given(seeds, tree_configs)
def test_tree_node_caches_agree_with_a_fresh_walk_through_breeding(seed, config):
    """Depth, size, bytecode and JSON form are kept on each (immutable, shared) node; through generations
    of crossover and mutation, whose offspring share subtrees with their parents, every tree's cached
    answers equal ones computed afresh from its nested-list form, and equality, hashing and repr ignore
    the caches."""
    from crawlies.optim.genomes import TreeNode

    rng = np.random.default_rng(seed)
    population = [_trees(rng, config, count=3) for _ in range(4)]
    for _ in range(4):
        for prog in population:
            for tree in prog.trees:
                x = tree.to_list()
                assert (tree.depth(), tree.size()) == (_ref_depth(x), _ref_size(x))
                assert tree.postfix() == _ref_postfix(x)
                ops_, values = tree.postfix_code()
                assert list(zip(ops_, values, strict=True)) == _ref_postfix(x)
                assert json.dumps(tree.json_form()) == json.dumps(x)
                fresh = TreeNode.from_list(x)
                assert fresh == tree and hash(fresh) == hash(tree) and repr(fresh) == repr(tree)
                assert TreeNode.from_list(tree.json_form()) == tree
            assert json.dumps(prog.json_form()) == json.dumps(prog.to_dict())
            assert TreeProgram.from_dict(prog.json_form()) == prog
        children = []
        for a, b in zip(population, population[1:] + population[:1], strict=True):
            c1, c2 = ops.tree_crossover(a, b, rng, config, tries=4)
            k = int(rng.integers(3))
            children.append(ops.with_tree(c1, k, ops.subtree_mutation(c1.trees[k], rng, config)))
            children.append(ops.with_tree(c2, k, ops.point_mutation(c2.trees[k], rng, sigma=0.3)))
        population = children[::2]


@pytest.mark.parametrize("method", ["tournament", "roulette", "rank"])
def test_select_on_prepared_fitness_draws_the_same_parents(method):
    """The GA prepares a generation's selection fitness once (NaN → -inf) and draws pairs from it: the same
    draws as selecting from the raw fitness."""
    from crawlies.optim.base import selection_fitness

    fitness = np.random.default_rng(1).normal(size=40)
    fitness[[3, 17]] = np.nan
    raw = ops.select(fitness, 50, np.random.default_rng(5), method)
    prepared = ops.select(selection_fitness(fitness), 50, np.random.default_rng(5), method, prepared=True)
    np.testing.assert_array_equal(raw, prepared)
