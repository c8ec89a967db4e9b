"""Expression trees: one tree per channel of operators (+ − × protected ÷, sin, cos, min, max, if-positive, …)
over terminals (time, constants, sensors such as own length, claw contact, body height and tilt).

Plain data with a JSON form and a float64 reference evaluation (:meth:`TreeNode.evaluate`) that the device
interpreter (``tree_value`` in :mod:`crawlies.kernels.control`) is tested against. Trees compile to postfix
bytecode whose codes are the device's (:data:`~crawlies.kernels.programs.TREE_OPERATORS`,
:data:`~crawlies.kernels.programs.TREE_TERMINALS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from crawlies.kernels.programs import (
    DEVICE_TREE_LIMITS,
    PROTECTED_DIV_EPS,
    TREE_OPERATORS,
    TREE_TERMINALS,
    TreeLimits,
)
from crawlies.optim.genomes.common import Perturbable, weighted_index

#: Terminals: name -> opcode. Sensors are per channel (LENGTH, CONTACT) or per body (HEIGHT, TILT).
TERMINALS = TREE_TERMINALS
#: Operators: name -> (opcode, arity).
OPERATORS = TREE_OPERATORS


@dataclass(frozen=True)
class TreeConfig:
    """Size limits of expression trees (the defaults are the device interpreter's,
    :data:`~crawlies.kernels.programs.DEVICE_TREE_LIMITS`).

    Attributes:
        max_depth: Deepest allowed node (a lone terminal has depth 1).
        max_size: Most nodes per tree.
        init_depth: Depth of random initial trees (ramped half-and-half up to this).
        stack_size: Interpreter stack capacity (must be >= max_depth + 2).
    """

    max_depth: int = DEVICE_TREE_LIMITS.max_depth
    max_size: int = DEVICE_TREE_LIMITS.max_size
    init_depth: int = 4
    stack_size: int = DEVICE_TREE_LIMITS.stack_size

    def __post_init__(self) -> None:
        if not 1 <= self.init_depth <= self.max_depth:
            raise ValueError(
                f"TreeConfig: expected 1 <= init_depth <= max_depth, got {self.init_depth}, {self.max_depth}"
            )
        if self.stack_size < self.max_depth + 2:
            raise ValueError(
                f"TreeConfig.stack_size: expected >= max_depth + 2 = {self.max_depth + 2}, got {self.stack_size}"
            )


@dataclass(frozen=True)
class TreeNode:
    """An expression node: an operator with children, or a terminal (``const`` carries ``value``)."""

    op: str
    value: float = 0.0
    children: tuple[TreeNode, ...] = ()

    # Nodes are immutable and subtrees are shared between parents and offspring, so what breeding and
    # compilation ask of every tree of a population each generation (depth, size, bytecode, JSON form) is
    # computed once per node and kept on it, as attributes outside the dataclass fields (equality, hashing
    # and repr ignore them).
    def depth(self) -> int:
        d = self.__dict__.get("_depth")
        if d is None:
            d = 1 + max((c.depth() for c in self.children), default=0)
            object.__setattr__(self, "_depth", d)
        return d

    def size(self) -> int:
        n = self.__dict__.get("_size")
        if n is None:
            n = 1 + sum(c.size() for c in self.children)
            object.__setattr__(self, "_size", n)
        return n

    def evaluate(self, sensors: dict[str, float]) -> float:
        """Reference evaluation in float64; ``sensors`` maps terminal names to values."""
        if self.op == "const":
            return float(self.value)
        if self.op in TERMINALS:
            return float(sensors[self.op])
        args = [c.evaluate(sensors) for c in self.children]
        return _apply_operator(self.op, args)

    def postfix(self) -> list[tuple[int, float]]:
        """Bytecode: (opcode, value) pairs, children before their operator."""
        ops, values = self.postfix_code()
        return list(zip(ops, values, strict=True))

    def postfix_code(self) -> tuple[tuple[int, ...], tuple[float, ...]]:
        """:meth:`postfix` as (opcodes, values), kept on the node it is asked of (a tree's root, in
        compilation; the nodes below are walked, not filled, so a population keeps one copy per tree)."""
        code = self.__dict__.get("_code")
        if code is None:
            ops: list[int] = []
            values: list[float] = []
            self._emit(ops, values)
            code = (tuple(ops), tuple(values))
            object.__setattr__(self, "_code", code)
        return code

    def _emit(self, ops: list[int], values: list[float]) -> None:
        for c in self.children:
            c._emit(ops, values)
        if self.op in TERMINALS:
            ops.append(TERMINALS[self.op])
            values.append(self.value)
        else:
            ops.append(OPERATORS[self.op][0])
            values.append(0.0)

    def to_list(self):
        if self.op == "const":
            return self.value
        if not self.children:
            return self.op
        return [self.op, *(c.to_list() for c in self.children)]

    def json_form(self):
        """:meth:`to_list` with tuples for lists, kept on every node (a population's checkpoint re-encodes
        only the nodes breeding created); ``json.dumps`` writes the same text for both, and :meth:`from_list`
        reads either."""
        form = self.__dict__.get("_json")
        if form is None:
            if self.op == "const":
                form = self.value
            elif not self.children:
                form = self.op
            else:
                form = (self.op, *(c.json_form() for c in self.children))
            object.__setattr__(self, "_json", form)  # not a field: equality, hashing and repr ignore it
        return form

    @classmethod
    def from_list(cls, x) -> TreeNode:
        if isinstance(x, (int, float)) and not isinstance(x, bool):
            return cls("const", float(x))
        if isinstance(x, str):
            if x not in TERMINALS or x == "const":
                raise ValueError(f"tree: expected a terminal in {sorted(set(TERMINALS) - {'const'})}, got {x!r}")
            return cls(x)
        if not isinstance(x, (list, tuple)) or not x or x[0] not in OPERATORS:
            raise ValueError(
                f"tree: expected [operator, ...children] with an operator in {sorted(OPERATORS)}, got {x!r}"
            )
        arity = OPERATORS[x[0]][1]
        if len(x) - 1 != arity:
            raise ValueError(f"tree: operator {x[0]!r}: expected {arity} children, got {len(x) - 1}")
        return cls(x[0], 0.0, tuple(cls.from_list(c) for c in x[1:]))


def _apply_operator(op: str, a: list[float]) -> float:
    if op == "add":
        return a[0] + a[1]
    if op == "sub":
        return a[0] - a[1]
    if op == "mul":
        return a[0] * a[1]
    if op == "div":
        return a[0] / a[1] if abs(a[1]) > PROTECTED_DIV_EPS else 1.0
    if op == "min":
        return min(a[0], a[1])
    if op == "max":
        return max(a[0], a[1])
    if op == "sin":
        return math.sin(a[0])
    if op == "cos":
        return math.cos(a[0])
    if op == "neg":
        return -a[0]
    if op == "abs":
        return abs(a[0])
    if op == "ifpos":
        return a[1] if a[0] > 0.0 else a[2]
    raise ValueError(f"unknown operator {op!r}")


@dataclass(frozen=True)
class TreeProgram(Perturbable):
    """One expression tree per channel; a muscle's command is clip(tree, -1, 1), a claw closes when > 0."""

    trees: tuple[TreeNode, ...]
    kind: str = field(default="trees", init=False)

    def validate(self, channel_count: int, config: TreeConfig | TreeLimits | None = None) -> None:
        """``ValueError`` naming the first bad tree unless there is one per channel within ``config``'s depth and
        size (the genome's :class:`TreeConfig`, or the limits the device compiles against)."""
        config = config or TreeConfig()
        if len(self.trees) != channel_count:
            raise ValueError(f"trees: count: expected one per channel = {channel_count}, got {len(self.trees)}")
        for k, t in enumerate(self.trees):
            if t.depth() > config.max_depth:
                raise ValueError(f"trees: tree {k}: depth: expected <= {config.max_depth}, got {t.depth()}")
            if t.size() > config.max_size:
                raise ValueError(f"trees: tree {k}: size: expected <= {config.max_size}, got {t.size()}")

    def commands(self, sensors: list[dict[str, float]]) -> NDArray[np.float64]:
        """Reference: commands for one control step; ``sensors[k]`` are channel k's terminal values."""
        return np.array([t.evaluate(s) for t, s in zip(self.trees, sensors, strict=True)])

    def to_dict(self) -> dict:
        return {"kind": self.kind, "trees": [t.to_list() for t in self.trees]}

    def json_form(self) -> dict:
        """The JSON-ready form checkpoints encode: :meth:`to_dict` with immutable tuples for lists, shared
        with the trees' nodes (see :meth:`TreeNode.json_form`); ``json.dumps`` writes the same text."""
        return {"kind": self.kind, "trees": tuple(t.json_form() for t in self.trees)}

    @classmethod
    def from_dict(cls, d: dict) -> TreeProgram:
        return cls(tuple(TreeNode.from_list(t) for t in d["trees"]))

    @classmethod
    def random(cls, rng: np.random.Generator, channel_count: int, config: TreeConfig | None = None) -> TreeProgram:
        config = config or TreeConfig()
        return cls(tuple(random_tree(rng, config.init_depth, grow=bool(rng.integers(2))) for _ in range(channel_count)))

    def perturbed(self, rng: np.random.Generator, sigma: float) -> TreeProgram:
        """Each constant × (1 + N(0, sigma²)), in depth-first order (see
        :meth:`~crawlies.optim.genomes.common.Perturbable.perturbed`)."""

        def walk(node: TreeNode) -> TreeNode:
            if node.op == "const":
                return TreeNode("const", float(node.value * (1.0 + sigma * rng.normal())))
            return replace(node, children=tuple(walk(c) for c in node.children)) if node.children else node

        return TreeProgram(tuple(walk(t) for t in self.trees))


def random_tree(rng: np.random.Generator, depth: int, *, grow: bool = True) -> TreeNode:
    """Koza's grow (terminals allowed early) or full method, down to ``depth`` levels."""
    if depth <= 1 or (grow and rng.random() < 0.3):
        return random_terminal(rng)
    names = list(OPERATORS)
    op = names[int(rng.integers(len(names)))]
    return TreeNode(op, 0.0, tuple(random_tree(rng, depth - 1, grow=grow) for _ in range(OPERATORS[op][1])))


def random_terminal(rng: np.random.Generator) -> TreeNode:
    names = list(TERMINALS)
    # time and constants are the raw material of rhythm: give them extra weight.
    name = names[weighted_index(rng, (3.0, 3.0, 1.0, 1.0, 1.0, 1.0))]
    if name == "const":
        return TreeNode("const", float(np.round(rng.uniform(-4.0, 4.0), 3)))
    return TreeNode(name)
