"""Every GA operator does exactly what its docstring says, not only something that keeps the genome valid.

Two kinds of check per operator (the invariants — lengths, depth and size limits, boxes — are in
test_ga_operators.py):

- *replayed draws*: a reference written here from the docstring consumes a twin of the operator's seeded
  generator, draw for draw, and must give the same offspring and leave the generator in the same state;
- *draw-free properties*: over many seeds, what any correct implementation must show — children differ
  from their parents, every admissible cut point occurs, a mutation changes one thing (the right one).

Either catches a crossover that returns its parents, a mutation that does nothing, or one that changes
the wrong slot, gene or subtree (scripts/mutation_check.py applies such bugs and checks that they fail here).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_ga_operators import FAST, channel_counts, opcode_configs, seeds, tree_configs
from test_optim_contract import OpcodeToyProblem, TreeToyProblem

from crawlies.optim import FunctionProblem, GAConfig, GeneticAlgorithm
from crawlies.optim import operators as ops
from crawlies.optim.genomes import (
    OPERATORS,
    WAVE_KINDS,
    OpcodeConfig,
    OpcodeProgram,
    TreeConfig,
    TreeNode,
    TreeProgram,
    random_group,
    random_op,
    random_terminal,
    random_tree,
    weighted_index,
)
from crawlies.optim.problem import _random_bounded_tree

#: Seeds of the draw-free checks: enough that a share of 0 or 1 is no accident.
MANY = range(400)


def _twins(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Two generators of one seed: one for the operator, one for the reference replaying its draws."""
    return np.random.default_rng(seed), np.random.default_rng(seed)


def _assert_same_stream(rng: np.random.Generator, ref: np.random.Generator) -> None:
    """The operator drew exactly what the reference drew: both generators are at the same point."""
    assert rng.bit_generator.state == ref.bit_generator.state


def _programs(seed: int, actuators: int, claws: int, config: OpcodeConfig) -> tuple[OpcodeProgram, OpcodeProgram]:
    rng = np.random.default_rng(seed)
    return OpcodeProgram.random(rng, actuators, claws, config), OpcodeProgram.random(rng, actuators, claws, config)


def _fixed_length(n: int) -> OpcodeConfig:
    return OpcodeConfig(min_ops=n, max_ops=n)


# -- op-codes: one-point crossover ---------------------------------------------------------------------------
def _ref_one_point(a: OpcodeProgram, b: OpcodeProgram, rng: np.random.Generator, config: OpcodeConfig):
    """(child 1 ops, child 2 ops, (i, j)) of the docstring: i uniform among the cuts of ``a`` that admit a cut
    of ``b``, j uniform among those; children a[:i] + b[j:] and b[:j] + a[i:] (the parents when none fits)."""
    la, lb, lo, hi = len(a.ops), len(b.ops), config.min_ops, config.max_ops
    cuts = [i for i in range(la + 1) if any(lo <= i + lb - j <= hi and lo <= j + la - i <= hi for j in range(lb + 1))]
    if not cuts:
        return a.ops, b.ops, None
    i = cuts[0] + int(rng.integers(len(cuts)))
    partners = [j for j in range(lb + 1) if lo <= i + lb - j <= hi and lo <= j + la - i <= hi]
    j = int(rng.integers(partners[0], partners[-1] + 1))
    return a.ops[:i] + b.ops[j:], b.ops[:j] + a.ops[i:], (i, j)


@FAST
@given(seeds, opcode_configs, channel_counts)
def test_one_point_crossover_swaps_the_tails_at_the_cuts_drawn(seed, config, channels):
    """Each child is a[:i] + b[j:] / b[:j] + a[i:] for the very cuts (i, j) drawn from the seeded generator."""
    a, b = _programs(seed, *channels, config)
    rng, ref = _twins(seed + 1)
    c1, c2 = ops.one_point_crossover(a, b, rng, config)
    e1, e2, _ = _ref_one_point(a, b, ref, config)
    assert (c1.ops, c2.ops) == (e1, e2)
    _assert_same_stream(rng, ref)


def _cut_pairs(a: OpcodeProgram, b: OpcodeProgram, c1: OpcodeProgram, c2: OpcodeProgram) -> list[tuple[int, int]]:
    """Every (i, j) with c1 = a[:i] + b[j:] and c2 = b[:j] + a[i:]."""
    return [(i, j) for i in range(len(a.ops) + 1) for j in range(len(b.ops) + 1)
            if c1.ops == a.ops[:i] + b.ops[j:] and c2.ops == b.ops[:j] + a.ops[i:]]


def test_one_point_crossover_draws_every_admissible_cut_pair_and_changes_the_parents():
    """Over many seeds every child pair is a tail swap at one cut pair, every admissible pair occurs, each
    admissible first cut about equally often, and most children differ from both parents."""
    config = OpcodeConfig(min_ops=2, max_ops=8)
    a = OpcodeProgram.random(np.random.default_rng(0), 3, 1, _fixed_length(5))
    b = OpcodeProgram.random(np.random.default_rng(1), 3, 1, _fixed_length(6))
    admissible = {(i, j) for i in range(6) for j in range(7) if 2 <= i + 6 - j <= 8 and 2 <= j + 5 - i <= 8}
    seen: Counter[tuple[int, int]] = Counter()
    changed = 0
    for seed in range(3000):
        c1, c2 = ops.one_point_crossover(a, b, np.random.default_rng(seed), config)
        pairs = _cut_pairs(a, b, c1, c2)
        assert len(pairs) == 1, (seed, pairs)
        seen[pairs[0]] += 1
        changed += all(c not in (a, b) for c in (c1, c2))
    assert set(seen) == admissible
    first = Counter(i for (i, _), n in seen.items() for _ in range(n))
    assert max(first.values()) < 1.3 * min(first.values())  # i uniform over the 6 admissible first cuts
    assert changed > 0.8 * 3000


# -- op-codes: mutations ---------------------------------------------------------------------------------------
def _ref_regroup(op, rng, actuators: int, config: OpcodeConfig):
    """A fresh group is drawn, then one of four genes taken from it (or, for the target, drawn anew)."""
    stride, count, shift, hold = random_group(rng, actuators, config)
    which = int(rng.integers(4))
    if which == 0:
        return replace(op, target=int(rng.integers(actuators)))
    if which == 1:
        return replace(op, stride=stride, count=count)
    return replace(op, shift=shift) if which == 2 else replace(op, hold=hold)


def _ref_replace_op(p, rng, actuators: int, claws: int, config: OpcodeConfig):
    k = int(rng.integers(len(p.ops)))
    out = list(p.ops)
    if out[k].kind in WAVE_KINDS and rng.random() < 0.5:
        out[k] = _ref_regroup(out[k], rng, actuators, config)
    else:
        out[k] = random_op(rng, actuators, claws, config)
    return tuple(out)


def _ref_retime(p, rng, config: OpcodeConfig, sigma: float):
    factor = float(np.exp(rng.normal(0.0, ops.TEMPO_SCALE * sigma)))  # NumPy's exp: math.exp differs in the last bit
    return tuple(replace(op, duration=min(max(op.duration * factor, config.min_duration), config.max_duration))
                 for op in p.ops)


def _ref_perturb_op(p, rng, config: OpcodeConfig, sigma: float):
    if rng.random() < ops.TEMPO_PROBABILITY:
        return _ref_retime(p, rng, config, sigma)
    k = int(rng.integers(len(p.ops)))
    op = p.ops[k]
    noise = rng.normal(0.0, sigma, size=2)
    span = config.max_duration - config.min_duration
    out = list(p.ops)
    out[k] = replace(op, magnitude=min(max(op.magnitude + noise[0], 0.0), 1.0),
                     duration=min(max(op.duration + noise[1] * span, config.min_duration), config.max_duration))
    return tuple(out)


def _ref_insert_op(p, rng, actuators: int, claws: int, config: OpcodeConfig):
    if len(p.ops) >= config.max_ops:
        return p.ops
    k = int(rng.integers(len(p.ops) + 1))
    return (*p.ops[:k], random_op(rng, actuators, claws, config), *p.ops[k:])


def _ref_delete_op(p, rng, config: OpcodeConfig):
    if len(p.ops) <= config.min_ops:
        return p.ops
    k = int(rng.integers(len(p.ops)))
    return p.ops[:k] + p.ops[k + 1 :]


#: name -> (operator, reference), both called as f(program, rng, (actuators, claws), config).
OPCODE_MUTATIONS = {
    "replace": (lambda p, rng, ch, c: ops.replace_op(p, rng, *ch, c),
                lambda p, rng, ch, c: _ref_replace_op(p, rng, *ch, c)),
    "perturb": (lambda p, rng, ch, c: ops.perturb_op(p, rng, c, 0.3),
                lambda p, rng, ch, c: _ref_perturb_op(p, rng, c, 0.3)),
    "retime": (lambda p, rng, ch, c: ops.retime(p, rng, c, 0.3),
               lambda p, rng, ch, c: _ref_retime(p, rng, c, 0.3)),
    "insert": (lambda p, rng, ch, c: ops.insert_op(p, rng, *ch, c),
               lambda p, rng, ch, c: _ref_insert_op(p, rng, *ch, c)),
    "delete": (lambda p, rng, ch, c: ops.delete_op(p, rng, c),
               lambda p, rng, ch, c: _ref_delete_op(p, rng, c)),
}


@pytest.mark.parametrize("name", OPCODE_MUTATIONS)
@FAST
@given(seed=seeds, config=opcode_configs, channels=channel_counts)
def test_opcode_mutation_replays_its_documented_draws(name, seed, config, channels):
    """Replacement, perturbation, tempo change, insertion and deletion each give what the reference gives from
    a twin generator (the slot, the noise and the new op drawn in the documented order), and draw no more."""
    operator, reference = OPCODE_MUTATIONS[name]
    p, _ = _programs(seed, *channels, config)
    rng, ref = _twins(seed + 1)
    assert operator(p, rng, channels, config).ops == reference(p, ref, channels, config)
    _assert_same_stream(rng, ref)


def _wave_op(seed: int, actuators: int = 6):
    """A random wave op (regroup_op's input)."""
    rng, config = np.random.default_rng(seed), OpcodeConfig()
    while (op := random_op(rng, actuators, 0, config)).kind not in WAVE_KINDS:
        pass
    return op


def test_regroup_op_redraws_exactly_one_group_gene():
    """A regrouped wave op is the reference's (twin generator), keeps kind, magnitude and duration, and differs
    in at most one of target, (stride, count), shift, hold — each of the four chosen about equally often."""
    config, genes = OpcodeConfig(), (("target",), ("stride", "count"), ("shift",), ("hold",))
    changed: Counter[tuple[str, ...]] = Counter()
    for seed in MANY:
        op = _wave_op(seed)
        rng, ref = _twins(seed + 1)
        new = ops.regroup_op(op, rng, 6, config)
        assert new == _ref_regroup(op, ref, 6, config)
        _assert_same_stream(rng, ref)
        assert (new.kind, new.magnitude, new.duration) == (op.kind, op.magnitude, op.duration)
        moved = [g for g in genes if [getattr(new, f) for f in g] != [getattr(op, f) for f in g]]
        assert len(moved) <= 1, moved
        changed.update(moved)
    assert len(changed) == 4 and min(changed.values()) > 0.1 * len(MANY)


def _differing_slots(p: OpcodeProgram, q: OpcodeProgram) -> list[int]:
    return [k for k, (x, y) in enumerate(zip(p.ops, q.ops, strict=True)) if x != y]


def test_replace_op_changes_one_slot_of_any_position():
    """Replacement changes one slot (every position in turn) and keeps the others; it nearly always changes it."""
    config, changed, where = _fixed_length(6), 0, Counter()
    for seed in MANY:
        p, _ = _programs(seed, 4, 1, config)
        q = ops.replace_op(p, np.random.default_rng(seed + 1), 4, 1, config)
        slots = _differing_slots(p, q)
        assert len(slots) <= 1
        changed += bool(slots)
        where.update(slots)
    assert changed > 0.95 * len(MANY) and set(where) == set(range(6))


def test_perturb_op_nudges_one_slots_magnitude_and_duration_or_the_tempo():
    """A perturbation nudges the magnitude and duration of one slot (kind, target, group kept) by about sigma
    of their ranges, or, about a quarter of the time, every duration by one factor."""
    config, sigma = OpcodeConfig(min_duration=0.01, max_duration=10.0), 0.02
    tempo, steps = 0, []
    for seed in MANY:
        p, _ = _programs(seed, 4, 1, replace(config, min_ops=5, max_ops=5))
        p = OpcodeProgram(tuple(replace(op, magnitude=0.5, duration=5.0) for op in p.ops))
        q = ops.perturb_op(p, np.random.default_rng(seed + 1), config, sigma)
        slots = _differing_slots(p, q)
        if len(slots) == len(p.ops):
            tempo += 1
            ratios = {round(y.duration / x.duration, 12) for x, y in zip(p.ops, q.ops, strict=True)}
            assert len(ratios) == 1 and [replace(y, duration=5.0) for y in q.ops] == list(p.ops)
            continue
        assert len(slots) == 1
        x, y = p.ops[slots[0]], q.ops[slots[0]]
        assert replace(y, magnitude=x.magnitude, duration=x.duration) == x
        span = config.max_duration - config.min_duration
        steps.append((y.magnitude - x.magnitude, (y.duration - x.duration) / span))
    assert abs(tempo / len(MANY) - ops.TEMPO_PROBABILITY) < 0.07
    np.testing.assert_allclose(np.std(steps, axis=0), sigma, rtol=0.15)


def test_retime_changes_the_tempo():
    """A tempo change scales the loop by a factor spread as exp(N(0, (TEMPO_SCALE · sigma)²)), not by 1."""
    config, sigma = OpcodeConfig(min_duration=1e-6, max_duration=1e6), 0.1
    p = OpcodeProgram.random(np.random.default_rng(0), 3, 0, config)
    factors = [ops.retime(p, np.random.default_rng(s), config, sigma).ops[0].duration / p.ops[0].duration
               for s in MANY]
    np.testing.assert_allclose(np.std(np.log(factors)), ops.TEMPO_SCALE * sigma, rtol=0.15)


def test_insert_and_delete_act_at_every_position():
    """Insertion puts one new op at any of the n + 1 positions and deletion removes any one of the n, keeping the
    rest in order."""
    config = OpcodeConfig(min_ops=2, max_ops=8)
    p = OpcodeProgram.random(np.random.default_rng(0), 3, 1, _fixed_length(5))
    inserted, deleted = set(), set()
    for seed in MANY:
        longer = ops.insert_op(p, np.random.default_rng(seed), 3, 1, config).ops
        at = next(k for k in range(6) if longer[:k] + longer[k + 1 :] == p.ops)
        inserted.add(at)
        shorter = ops.delete_op(p, np.random.default_rng(seed), config).ops
        deleted.add(next(k for k in range(5) if p.ops[:k] + p.ops[k + 1 :] == shorter))
    assert inserted == set(range(6)) and deleted == set(range(5))


# -- trees -------------------------------------------------------------------------------------------------------
def _preorder(tree: TreeNode, path: tuple[int, ...] = ()):
    yield path, tree
    for k, child in enumerate(tree.children):
        yield from _preorder(child, (*path, k))


def _ref_replace(tree: TreeNode, path: tuple[int, ...], new: TreeNode) -> TreeNode:
    if not path:
        return new
    return TreeNode(tree.op, tree.value, tuple(_ref_replace(c, path[1:], new) if k == path[0] else c
                                               for k, c in enumerate(tree.children)))


def _tree(seed: int, config: TreeConfig | None = None) -> TreeNode:
    return _random_bounded_tree(np.random.default_rng(seed), config or TreeConfig())


@FAST
@given(seeds)
def test_tree_nodes_and_replace_subtree_address_the_right_nodes(seed):
    """tree_nodes lists (path, node) in pre-order, and replace_subtree puts a new node at the path given,
    leaving every node off that path as it was."""
    tree = _tree(seed)
    assert ops.tree_nodes(tree) == list(_preorder(tree))
    marker = TreeNode("const", 123456.0)
    for path, _ in _preorder(tree):
        assert ops.replace_subtree(tree, path, marker) == _ref_replace(tree, path, marker)


def _ref_pick(tree: TreeNode, rng: np.random.Generator):
    """Koza: an internal node with probability INTERNAL_NODE_PROBABILITY (when there is one), else a leaf."""
    nodes = list(_preorder(tree))
    internal, leaves = [n for n in nodes if n[1].children], [n for n in nodes if not n[1].children]
    pool = internal if internal and rng.random() < ops.INTERNAL_NODE_PROBABILITY else leaves
    return pool[int(rng.integers(len(pool)))]


def _ref_subtree_crossover(a: TreeNode, b: TreeNode, rng: np.random.Generator, config: TreeConfig, tries: int):
    for _ in range(tries):
        pa, sa = _ref_pick(a, rng)
        pb, sb = _ref_pick(b, rng)
        fit_a = len(pa) + sb.depth() <= config.max_depth and a.size() - sa.size() + sb.size() <= config.max_size
        fit_b = len(pb) + sa.depth() <= config.max_depth and b.size() - sb.size() + sa.size() <= config.max_size
        if fit_a and fit_b:
            return _ref_replace(a, pa, sb), _ref_replace(b, pb, sa)
    return a, b


@FAST
@given(seeds, tree_configs, st.integers(1, 8))
def test_subtree_crossover_swaps_the_subtrees_drawn(seed, config, tries):
    """Each child is its parent with the subtree at the drawn point replaced by the other parent's drawn
    subtree (the first pair of points, of at most ``tries``, whose swap fits the limits)."""
    a, b = _tree(seed, config), _tree(seed + 1, config)
    rng, ref = _twins(seed + 2)
    assert ops.subtree_crossover(a, b, rng, config, tries=tries) == _ref_subtree_crossover(a, b, ref, config, tries)
    _assert_same_stream(rng, ref)


def test_subtree_crossover_exchanges_material_between_the_parents():
    """Over many seeds most crossovers give two children unlike either parent, and each child is a parent with
    one subtree swapped for a subtree of the other."""
    config, changed = TreeConfig(), 0
    for seed in MANY:
        a, b = _tree(2 * seed), _tree(2 * seed + 1)
        c1, c2 = ops.subtree_crossover(a, b, np.random.default_rng(seed), config)
        changed += c1 not in (a, b) and c2 not in (a, b)
        subtrees_b, subtrees_a = {n for _, n in _preorder(b)}, {n for _, n in _preorder(a)}
        assert any(_ref_replace(a, p, s) == c1 for p, _ in _preorder(a) for s in subtrees_b)
        assert any(_ref_replace(b, p, s) == c2 for p, _ in _preorder(b) for s in subtrees_a)
    assert changed > 0.5 * len(MANY)  # 67 %: the rest swap equal leaves, or found no swap within the limits


@FAST
@given(seeds, tree_configs)
def test_tree_crossover_crosses_one_channel_and_keeps_the_others(seed, config):
    """Program crossover draws one channel, crosses that channel's trees (the same channel in both parents) and
    passes every other tree through unchanged."""
    a = TreeProgram(tuple(_tree(seed + k, config) for k in range(3)))
    b = TreeProgram(tuple(_tree(seed + 10 + k, config) for k in range(3)))
    rng, ref = _twins(seed + 20)
    c1, c2 = ops.tree_crossover(a, b, rng, config, tries=4)
    k = int(ref.integers(3))
    e1, e2 = _ref_subtree_crossover(a.trees[k], b.trees[k], ref, config, 4)
    assert c1.trees == (*a.trees[:k], e1, *a.trees[k + 1 :]) and c2.trees == (*b.trees[:k], e2, *b.trees[k + 1 :])
    _assert_same_stream(rng, ref)


def _ref_point_mutation(tree: TreeNode, rng: np.random.Generator, sigma: float) -> TreeNode:
    nodes = list(_preorder(tree))
    path, node = nodes[int(rng.integers(len(nodes)))]
    if node.children:
        same = [name for name, (_, arity) in OPERATORS.items() if arity == len(node.children) and name != node.op]
        if not same:
            return tree
        new = TreeNode(same[int(rng.integers(len(same)))], 0.0, node.children)
    elif node.op == "const":
        new = TreeNode("const", float(node.value + rng.normal(0.0, sigma * ops.CONST_RANGE)))
    else:
        new = random_terminal(rng)
    return _ref_replace(tree, path, new)


def _ref_subtree_mutation(tree: TreeNode, rng: np.random.Generator, config: TreeConfig, tries: int) -> TreeNode:
    nodes = list(_preorder(tree))
    for _ in range(tries):
        path, node = nodes[int(rng.integers(len(nodes)))]
        room = min(config.max_depth - len(path), config.init_depth)
        new = random_tree(rng, int(rng.integers(1, room + 1)), grow=True)
        if tree.size() - node.size() + new.size() <= config.max_size:
            return _ref_replace(tree, path, new)
    return tree


@FAST
@given(seeds, tree_configs, st.floats(0.0, 2.0))
def test_tree_mutations_replay_their_documented_draws(seed, config, sigma):
    """Point and subtree mutation give what the references give from a twin generator: the node drawn, its new
    operator, constant or terminal, and the random subtree grown in its place."""
    tree = _tree(seed, config)
    rng, ref = _twins(seed + 1)
    assert ops.point_mutation(tree, rng, sigma) == _ref_point_mutation(tree, ref, sigma)
    _assert_same_stream(rng, ref)
    assert ops.subtree_mutation(tree, rng, config, tries=3) == _ref_subtree_mutation(tree, ref, config, 3)
    _assert_same_stream(rng, ref)


def test_point_mutation_changes_one_node_and_keeps_the_shape():
    """A point mutation changes one node (op or constant) of the same arity, its children kept; most change one."""
    changed, const_steps = 0, []
    for seed in MANY:
        tree = _tree(seed)
        new = ops.point_mutation(tree, np.random.default_rng(seed + 1), sigma=0.1)
        before, after = list(_preorder(tree)), list(_preorder(new))
        assert [p for p, _ in before] == [p for p, _ in after]
        diff = [(x, y) for (_, x), (_, y) in zip(before, after, strict=True) if (x.op, x.value) != (y.op, y.value)]
        assert len(diff) <= 1
        if diff:
            changed += 1
            (x, y), = diff
            assert len(x.children) == len(y.children) and x.children == y.children
            if x.op == y.op == "const":
                const_steps.append(y.value - x.value)
    assert changed > 0.7 * len(MANY)
    np.testing.assert_allclose(np.std(const_steps), 0.1 * ops.CONST_RANGE, rtol=0.3)


def test_subtree_mutation_replaces_one_subtree():
    """A subtree mutation changes the tree below one node only, and nearly always changes it."""
    config, changed = TreeConfig(), 0
    for seed in MANY:
        tree = _tree(seed)
        new = ops.subtree_mutation(tree, np.random.default_rng(seed + 1), config)
        changed += new != tree
        assert any(_ref_replace(tree, p, s) == new for p, _ in _preorder(tree) for _, s in _preorder(new))
    assert changed > 0.8 * len(MANY)


# -- vectors (CPG and gait genomes: the unit box) ---------------------------------------------------------------
def _unit_box_parents(seed: int, dimension: int = 12):
    rng = np.random.default_rng(seed)
    return rng.random(dimension), rng.random(dimension), np.zeros(dimension), np.ones(dimension)


@FAST
@given(seeds, st.floats(0.0, 2.0))
def test_blend_crossover_is_blx_alpha_of_the_uniforms_drawn(seed, alpha):
    """Each BLX-α gene is min − α d + u (1 + 2α) d for the uniform u drawn (d = |a − b|), clipped to the box."""
    a, b, lower, upper = _unit_box_parents(seed)
    rng, ref = _twins(seed + 1)
    c1, c2 = ops.blend_crossover(a, b, rng, alpha=alpha, lower=lower, upper=upper)
    lo, d = np.minimum(a, b), np.abs(a - b)
    expected = np.clip(lo - alpha * d + ref.random((2, a.size)) * (1.0 + 2.0 * alpha) * d, lower, upper)
    np.testing.assert_array_equal(np.stack([c1, c2]), expected)
    _assert_same_stream(rng, ref)


def test_blend_crossover_fills_the_widened_interval():
    """With α = 0.5 in a wide box, children are new genomes that fill [min − d/2, max + d/2]: half of the genes
    outside the parents' interval, a quarter on each side."""
    a, b = np.full(20_000, 0.4), np.full(20_000, 0.6)
    rng = np.random.default_rng(0)
    c1, c2 = ops.blend_crossover(a, b, rng, alpha=0.5, lower=np.full(a.size, -10.0), upper=np.full(a.size, 10.0))
    genes = np.concatenate([c1, c2])
    assert genes.min() >= 0.3 and genes.max() <= 0.7
    np.testing.assert_allclose([np.mean(genes < 0.4), np.mean(genes > 0.6)], 0.25, atol=0.02)
    assert not np.any(c1 == c2)


@FAST
@given(seeds, st.floats(0.0, 1.0))
def test_gaussian_mutation_adds_the_noise_drawn(seed, sigma):
    """Gaussian mutation adds N(0, 1) draws × sigma × each gene's range, clipped to the box."""
    x, _, lower, upper = _unit_box_parents(seed)
    lower, upper = lower - 1.0, upper * 3.0
    rng, ref = _twins(seed + 1)
    expected = np.clip(x + ref.normal(0.0, 1.0, x.size) * sigma * (upper - lower), lower, upper)
    np.testing.assert_array_equal(ops.gaussian_mutation(x, rng, sigma=sigma, lower=lower, upper=upper), expected)
    _assert_same_stream(rng, ref)


def test_gaussian_mutation_moves_every_gene_by_sigma_of_its_range():
    """Every gene moves, with a spread of sigma × its own range."""
    x, ranges = np.zeros(20_000), np.repeat([1.0, 4.0], 10_000)
    y = ops.gaussian_mutation(x, np.random.default_rng(0), sigma=0.01, lower=-ranges / 2, upper=ranges / 2)
    assert np.all(y != x)
    np.testing.assert_allclose([np.std(y[:10_000]), np.std(y[10_000:])], [0.01, 0.04], rtol=0.03)


# -- the GA calls each operator as configured ---------------------------------------------------------------------
def _bound_ga(problem, config: GAConfig, seed: int) -> GeneticAlgorithm:
    ga = GeneticAlgorithm(config)
    ga.setup(problem, seed=seed)
    return ga


@pytest.mark.parametrize("which", range(4))
def test_ga_mutates_op_codes_with_the_operator_its_weights_pick(which):
    """With one op-code mutation weight set, the GA's mutation is that operator (replace, perturb, insert,
    delete) with the problem's bounds and the configured sigma, after the draw that picks it."""
    problem, weights = OpcodeToyProblem(), tuple(float(k == which) for k in range(4))
    ga = _bound_ga(problem, GAConfig(population=4, opcode_mutation_weights=weights, mutation_sigma=0.3), 7)
    genome = OpcodeProgram.random(np.random.default_rng(3), 3, 1, OpcodeConfig(min_ops=4, max_ops=6))
    ref = np.random.default_rng(7)
    got = ga._mutate(genome)
    assert weighted_index(ref, weights) == which
    config = problem.opcodes
    expected = (lambda: ops.replace_op(genome, ref, 3, 1, config), lambda: ops.perturb_op(genome, ref, config, 0.3),
                lambda: ops.insert_op(genome, ref, 3, 1, config), lambda: ops.delete_op(genome, ref, config))[which]()
    assert got == expected and got != genome
    assert ga.rng.random() == ref.random()


@pytest.mark.parametrize("which", range(2))
def test_ga_mutates_trees_with_the_operator_its_weights_pick(which):
    """With one tree mutation weight set, the GA mutates one drawn channel by point or subtree mutation."""
    problem, weights = TreeToyProblem(), tuple(float(k == which) for k in range(2))
    ga = _bound_ga(problem, GAConfig(population=4, tree_mutation_weights=weights, mutation_sigma=0.3), 5)
    genome = problem.random_genome(np.random.default_rng(2))
    ref = np.random.default_rng(5)
    got = ga._mutate(genome)
    k = int(ref.integers(2))
    assert weighted_index(ref, weights) == which
    tree = (ops.point_mutation(genome.trees[k], ref, 0.3) if which == 0 else
            ops.subtree_mutation(genome.trees[k], ref, problem.trees, tries=ga.config.crossover_tries))
    assert got == ops.with_tree(genome, k, tree)


def test_ga_crosses_and_mutates_each_genome_kind_with_its_operators():
    """The GA's crossover is one-point for op-codes, subtree for trees, BLX-α (its alpha, the problem's box) for
    vectors, and a vector's mutation Gaussian with the configured sigma."""
    config = GAConfig(population=4, blend_alpha=0.3, mutation_sigma=0.2)
    opcodes, trees, vectors = OpcodeToyProblem(), TreeToyProblem(), FunctionProblem("sphere", 4)
    cases = [
        (opcodes, lambda a, b, r: ops.one_point_crossover(a, b, r, opcodes.opcodes)),
        (trees, lambda a, b, r: ops.tree_crossover(a, b, r, trees.trees, tries=config.crossover_tries)),
        (vectors, lambda a, b, r: ops.blend_crossover(a, b, r, alpha=0.3, lower=vectors.lower, upper=vectors.upper)),
    ]
    for problem, crossover in cases:
        ga = _bound_ga(problem, config, 9)
        a, b = problem.random_genome(np.random.default_rng(1)), problem.random_genome(np.random.default_rng(2))
        got, expected = ga._crossover(a, b), crossover(a, b, np.random.default_rng(9))
        for g, e in zip(got, expected, strict=True):
            assert np.array_equal(g, e) if problem is vectors else g == e
    ga = _bound_ga(vectors, config, 4)
    x = vectors.random_genome(np.random.default_rng(0))
    expected = ops.gaussian_mutation(x, np.random.default_rng(4), sigma=0.2, lower=vectors.lower, upper=vectors.upper)
    np.testing.assert_array_equal(ga._mutate(x), expected)
