"""Genetic operators: selection, crossover and mutation for op-code sequences, expression trees and vectors.

Every operator takes the caller's ``numpy.random.Generator`` (the optimizer owns the only one) and
returns new genomes; inputs are never modified. All operators keep their genome's invariants: op-code
programs stay within ``OpcodeConfig`` length and parameter bounds with valid targets, trees within
``TreeConfig.max_depth``/``max_size``, vectors within their box.

References: Goldberg (1989) for roulette selection and one-point crossover; Baker (1985) for linear
ranking; Koza (1992) for subtree crossover (90 % internal crossover points) and subtree mutation;
Eshelman & Schaffer (1993) for blend crossover BLX-α.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from crawlies.optim.base import selection_fitness
from crawlies.optim.genomes import (
    OP_CLOSE,
    OP_CONTRACT,
    OP_EXTEND,
    OP_NOTHING,
    OP_OPEN,
    OPERATORS,
    WAVE_KINDS,
    Op,
    OpcodeConfig,
    OpcodeProgram,
    TreeConfig,
    TreeNode,
    TreeProgram,
    random_group,
    random_op,
    random_terminal,
    random_tree,
)

SELECTIONS = ("tournament", "roulette", "rank")
#: Koza's probability of choosing an internal node (not a leaf) as a crossover point.
INTERNAL_NODE_PROBABILITY = 0.9
#: Range of tree constants drawn by ``random_terminal`` [-]: point mutation perturbs on this scale.
CONST_RANGE = 8.0
#: Probability that an op-code parameter perturbation is a tempo change of the whole loop instead.
TEMPO_PROBABILITY = 0.25
#: Log-scale standard deviation of a tempo change per unit ``mutation_sigma`` (σ = 0.1: about ±20 %).
TEMPO_SCALE = 2.0


# -- selection -----------------------------------------------------------------------------------------------
def select(
    fitness: NDArray[np.float64],
    count: int,
    rng: np.random.Generator,
    method: str = "tournament",
    *,
    tournament_size: int = 3,
    rank_pressure: float = 1.7,
    prepared: bool = False,
) -> NDArray[np.int64]:
    """Indices of ``count`` parents drawn from a population with ``fitness`` (NaN is treated as ``-inf``;
    ``prepared``: ``fitness`` is already :func:`~crawlies.optim.base.selection_fitness`'s, as when one
    generation's parents are drawn pair by pair).

    Methods:
        ``tournament``: the best of ``tournament_size`` uniform draws (with replacement).
        ``roulette``: probability ∝ f − min f + δ, with δ = 1 % of the fitness range (1 if all equal), so
            negative fitness works and the worst keeps a small chance; non-finite fitness gets none.
        ``rank``: Baker's linear ranking, p_i = ((2 − s) + 2 (s − 1) r_i / (n − 1)) / n for rank r_i
            (0 = worst) and selection pressure s = ``rank_pressure`` in [1, 2].
    """
    f = fitness if prepared else selection_fitness(fitness)
    n = f.size
    if n == 0:
        raise ValueError("select: expected a non-empty population, got none")
    if method == "tournament":
        # One flat draw (the same stream as size=(count, tournament_size)); each row's first best in Python,
        # as np.argmax picks it: for a pair of parents NumPy's per-call overhead was most of the cost.
        draws = rng.integers(n, size=count * tournament_size).tolist()
        rows = (draws[r : r + tournament_size] for r in range(0, len(draws), tournament_size))
        return np.array([max(row, key=f.item) for row in rows], dtype=np.int64)
    if method == "roulette":
        finite = np.isfinite(f)
        if not finite.any():
            return rng.integers(n, size=count)
        lo, hi = f[finite].min(), f[finite].max()
        delta = 0.01 * (hi - lo) if hi > lo else 1.0
        weights = np.where(finite, np.where(finite, f, lo) - lo + delta, 0.0)
        return rng.choice(n, size=count, p=weights / weights.sum())
    if method == "rank":
        if n == 1:
            return np.zeros(count, dtype=np.int64)
        ranks = np.empty(n)
        ranks[np.argsort(f, kind="stable")] = np.arange(n)
        p = ((2.0 - rank_pressure) + 2.0 * (rank_pressure - 1.0) * ranks / (n - 1)) / n
        return rng.choice(n, size=count, p=p / p.sum())
    raise ValueError(f"selection: expected one of {SELECTIONS}, got {method!r}")


# -- op-code sequences -----------------------------------------------------------------------------------------
def one_point_crossover(
    a: OpcodeProgram, b: OpcodeProgram, rng: np.random.Generator, config: OpcodeConfig
) -> tuple[OpcodeProgram, OpcodeProgram]:
    """Cut each parent at its own random point and swap the tails (GAlib's variable-length one-point).

    Cut points are drawn so both children stay within [``min_ops``, ``max_ops``]: a cut i of ``a`` is
    chosen uniformly among those admitting a valid cut of ``b``, then j uniformly among those.
    """
    la, lb = len(a.ops), len(b.ops)
    lo, hi = config.min_ops, config.max_ops
    cuts = crossover_cuts(la, lb, lo, hi)
    if cuts is None:
        return a, b
    i = cuts[0] + int(rng.integers(cuts[1] - cuts[0] + 1))
    j_lo, j_hi = crossover_partner_cuts(i, la, lb, lo, hi)
    j = int(rng.integers(j_lo, j_hi + 1))
    return OpcodeProgram(a.ops[:i] + b.ops[j:]), OpcodeProgram(b.ops[:j] + a.ops[i:])


def crossover_partner_cuts(i: int, la: int, lb: int, lo: int, hi: int) -> tuple[int, int]:
    """[j_lo, j_hi]: the cuts j of a length-``lb`` parent that, with cut ``i`` of a length-``la`` one, keep
    both children in [``lo``, ``hi``] ops (child 1 = a[:i] + b[j:] has i + lb − j, child 2 = b[:j] + a[i:]
    has j + la − i); empty when j_lo > j_hi."""
    return max(0, i + lb - hi, lo - la + i), min(lb, i + lb - lo, hi - la + i)


def crossover_cuts(la: int, lb: int, lo: int, hi: int) -> tuple[int, int] | None:
    """[i_lo, i_hi]: the cuts i of the first parent that some cut of the second admits
    (:func:`crossover_partner_cuts` non-empty), in closed form — each pair of its bounds compared; ``None``
    when there is none."""
    i_lo, i_hi = max(0, lo - lb, la - hi), min(la, hi, la + lb - lo)
    if not (2 * lo <= la + lb <= 2 * hi and lo <= hi and i_lo <= i_hi):
        return None
    return i_lo, i_hi


def replace_op(
    p: OpcodeProgram, rng: np.random.Generator, actuator_count: int, claw_count: int, config: OpcodeConfig
) -> OpcodeProgram:
    """Op-code replacement: one random slot becomes a fresh random op; a wave op, half the time, a neighbour
    instead (one of its group genes — target, stride/count, shift, hold — redrawn, magnitude and duration
    kept)."""
    k = int(rng.integers(len(p.ops)))
    ops = list(p.ops)
    if ops[k].kind in WAVE_KINDS and rng.random() < 0.5:
        ops[k] = regroup_op(ops[k], rng, actuator_count, config)
    else:
        ops[k] = random_op(rng, actuator_count, claw_count, config)
    return OpcodeProgram(tuple(ops))


def _with(op: Op, *, target: int | None = None, magnitude: float | None = None, duration: float | None = None,
          stride: int | None = None, count: int | None = None, shift: int | None = None,
          hold: int | None = None) -> Op:
    """``dataclasses.replace(op, ...)`` for the fields given, built directly (replace costs twice as much, and
    breeding calls it for every slot a tempo change touches)."""
    return Op(op.kind, op.target if target is None else target, op.magnitude if magnitude is None else magnitude,
              op.duration if duration is None else duration, op.stride if stride is None else stride,
              op.count if count is None else count, op.shift if shift is None else shift,
              op.hold if hold is None else hold)


def regroup_op(op: Op, rng: np.random.Generator, actuator_count: int, config: OpcodeConfig) -> Op:
    """A wave op with one group gene redrawn: its first member, its stride and size, its shift or its hold."""
    stride, count, shift, hold = random_group(rng, actuator_count, config)
    which = int(rng.integers(4))
    if which == 0:
        return _with(op, target=int(rng.integers(actuator_count)))
    if which == 1:
        return _with(op, stride=stride, count=count)
    if which == 2:
        return _with(op, shift=shift)
    return _with(op, hold=hold)


def perturb_op(p: OpcodeProgram, rng: np.random.Generator, config: OpcodeConfig, sigma: float) -> OpcodeProgram:
    """Parameter perturbation: one slot's magnitude and duration get Gaussian noise of ``sigma`` × their
    range, clipped to [0, 1] and [``min_duration``, ``max_duration``]; with probability
    :data:`TEMPO_PROBABILITY` instead a tempo change (:func:`retime`)."""
    if rng.random() < TEMPO_PROBABILITY:
        return retime(p, rng, config, sigma)
    k = int(rng.integers(len(p.ops)))
    op = p.ops[k]
    span = config.max_duration - config.min_duration
    noise = rng.normal(0.0, sigma, size=2)
    magnitude = _clip(float(op.magnitude + noise[0]), 0.0, 1.0)
    duration = _clip(float(op.duration + noise[1] * span), config.min_duration, config.max_duration)
    ops = list(p.ops)
    ops[k] = _with(op, magnitude=magnitude, duration=duration)
    return OpcodeProgram(tuple(ops))


def _clip(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` for a finite scalar, without NumPy's per-call overhead (~10 µs)."""
    return min(max(x, lo), hi)


def retime(p: OpcodeProgram, rng: np.random.Generator, config: OpcodeConfig, sigma: float) -> OpcodeProgram:
    """Tempo change: every slot's duration times one factor exp(N(0, (``TEMPO_SCALE`` · ``sigma``)²)), clipped
    to [``min_duration``, ``max_duration``] — the loop speeds up or slows down keeping its pattern."""
    factor = float(np.exp(rng.normal(0.0, TEMPO_SCALE * sigma)))
    return OpcodeProgram(
        tuple(
            _with(op, duration=_clip(op.duration * factor, config.min_duration, config.max_duration))
            for op in p.ops
        )
    )


def insert_op(
    p: OpcodeProgram, rng: np.random.Generator, actuator_count: int, claw_count: int, config: OpcodeConfig
) -> OpcodeProgram:
    """Insertion of a random op at a random position (unchanged at ``max_ops``)."""
    if len(p.ops) >= config.max_ops:
        return p
    k = int(rng.integers(len(p.ops) + 1))
    return OpcodeProgram((*p.ops[:k], random_op(rng, actuator_count, claw_count, config), *p.ops[k:]))


def delete_op(p: OpcodeProgram, rng: np.random.Generator, config: OpcodeConfig) -> OpcodeProgram:
    """Deletion of a random op (unchanged at ``min_ops``)."""
    if len(p.ops) <= config.min_ops:
        return p
    k = int(rng.integers(len(p.ops)))
    return OpcodeProgram(p.ops[:k] + p.ops[k + 1 :])


def op_is_valid(op: Op, actuator_count: int, claw_count: int) -> bool:
    """Whether an op's kind and target exist for these channel counts."""
    if op.kind == OP_NOTHING:
        return op.target == 0
    if op.kind in (OP_CONTRACT, OP_EXTEND):
        return 0 <= op.target < actuator_count and (op.stride, op.count, op.shift, op.hold) == (1, 1, 0, 0)
    if op.kind in WAVE_KINDS:
        return 0 <= op.target < actuator_count and op.stride >= 1 and 1 <= op.count <= actuator_count
    if op.kind in (OP_CLOSE, OP_OPEN):
        return 0 <= op.target < claw_count and (op.stride, op.count, op.shift, op.hold) == (1, 1, 0, 0)
    return False


# -- expression trees -----------------------------------------------------------------------------------------
Path = tuple[int, ...]


def tree_nodes(tree: TreeNode) -> list[tuple[Path, TreeNode]]:
    """Every node with its path of child indices from the root (pre-order)."""
    out: list[tuple[Path, TreeNode]] = []
    stack: list[tuple[Path, TreeNode]] = [((), tree)]
    while stack:
        path, node = stack.pop()
        out.append((path, node))
        stack.extend(((*path, k), c) for k, c in reversed(list(enumerate(node.children))))
    return out


def replace_subtree(tree: TreeNode, path: Path, new: TreeNode) -> TreeNode:
    """A copy of ``tree`` with the subtree at ``path`` replaced by ``new``."""
    if not path:
        return new
    k = path[0]
    children = list(tree.children)
    children[k] = replace_subtree(children[k], path[1:], new)
    return TreeNode(tree.op, tree.value, tuple(children))


def _pick_node(nodes: list[tuple[Path, TreeNode]], rng: np.random.Generator) -> tuple[Path, TreeNode]:
    internal = [n for n in nodes if n[1].children]
    leaves = [n for n in nodes if not n[1].children]
    pool = internal if internal and rng.random() < INTERNAL_NODE_PROBABILITY else leaves
    return pool[int(rng.integers(len(pool)))]


def subtree_crossover(
    a: TreeNode, b: TreeNode, rng: np.random.Generator, config: TreeConfig, *, tries: int = 8
) -> tuple[TreeNode, TreeNode]:
    """Swap a random subtree of ``a`` with one of ``b``; retry up to ``tries`` times for children within
    ``max_depth``/``max_size``, else return the parents."""
    nodes_a, nodes_b = tree_nodes(a), tree_nodes(b)
    size_a, size_b = a.size(), b.size()
    for _ in range(tries):
        pa, sa = _pick_node(nodes_a, rng)
        pb, sb = _pick_node(nodes_b, rng)
        # a node at path p sits at depth len(p) + 1, so a subtree s placed there reaches len(p) + depth(s)
        ok_a = len(pa) + sb.depth() <= config.max_depth and size_a - sa.size() + sb.size() <= config.max_size
        ok_b = len(pb) + sa.depth() <= config.max_depth and size_b - sb.size() + sa.size() <= config.max_size
        if ok_a and ok_b:
            return replace_subtree(a, pa, sb), replace_subtree(b, pb, sa)
    return a, b


def point_mutation(tree: TreeNode, rng: np.random.Generator, sigma: float) -> TreeNode:
    """Change one node in place, keeping the shape: an operator becomes another of the same arity, a
    constant is perturbed by N(0, (``sigma`` · CONST_RANGE)²), any other terminal becomes a random one."""
    nodes = tree_nodes(tree)
    path, node = nodes[int(rng.integers(len(nodes)))]
    if node.children:
        arity = len(node.children)
        same = [name for name, (_, ar) in OPERATORS.items() if ar == arity and name != node.op]
        if not same:
            return tree
        new = TreeNode(same[int(rng.integers(len(same)))], 0.0, node.children)
    elif node.op == "const":
        new = TreeNode("const", float(node.value + rng.normal(0.0, sigma * CONST_RANGE)))
    else:
        new = random_terminal(rng)
    return replace_subtree(tree, path, new)


def subtree_mutation(tree: TreeNode, rng: np.random.Generator, config: TreeConfig, *, tries: int = 8) -> TreeNode:
    """Replace a random subtree by a random "grow" tree that fits the depth and size limits."""
    nodes = tree_nodes(tree)
    size = tree.size()
    for _ in range(tries):
        path, node = nodes[int(rng.integers(len(nodes)))]
        room = min(config.max_depth - len(path), config.init_depth)
        new = random_tree(rng, int(rng.integers(1, room + 1)), grow=True)
        if size - node.size() + new.size() <= config.max_size:
            return replace_subtree(tree, path, new)
    return tree


def tree_crossover(
    a: TreeProgram, b: TreeProgram, rng: np.random.Generator, config: TreeConfig, *, tries: int = 8
) -> tuple[TreeProgram, TreeProgram]:
    """Subtree crossover on one random channel (the same channel in both parents)."""
    k = int(rng.integers(len(a.trees)))
    ca, cb = subtree_crossover(a.trees[k], b.trees[k], rng, config, tries=tries)
    return with_tree(a, k, ca), with_tree(b, k, cb)


def with_tree(p: TreeProgram, k: int, tree: TreeNode) -> TreeProgram:
    """A copy of ``p`` with channel ``k``'s tree replaced."""
    trees = list(p.trees)
    trees[k] = tree
    return TreeProgram(tuple(trees))


# -- vectors ------------------------------------------------------------------------------------------------------
def blend_crossover(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    alpha: float,
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """BLX-α: each gene uniform in [min − α d, max + α d] with d = |a − b|, clipped to the box."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    d = hi - lo
    u = rng.random((2, a.size))
    children = lo - alpha * d + u * (1.0 + 2.0 * alpha) * d
    children = np.clip(children, lower, upper)
    return children[0], children[1]


def gaussian_mutation(
    x: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    sigma: float,
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Every gene plus N(0, (``sigma`` × its range)²), clipped to the box."""
    return np.clip(x + rng.normal(0.0, 1.0, x.size) * sigma * (upper - lower), lower, upper)
