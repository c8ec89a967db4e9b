"""Controller genomes ("brains"): op-code sequences, expression trees and periodic (CPG) controllers.

These are plain data with a JSON form and a plain-Python evaluation (the reference the device
interpreter in :mod:`crawlies.kernels.control` is tested against). Every controller writes one command
per *channel* of its creature: muscles, then actuated angular springs (commands in [-1, 1]), then claws
(closed when the command is > 0). See :mod:`crawlies.creatures.spec`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

CONTROLLER_FORMAT_VERSION = 1
CONTROLLER_KINDS = ("opcodes", "trees", "cpg")

# -- op-code sequences ---------------------------------------------------------------------------------
OP_NOTHING, OP_CONTRACT, OP_EXTEND, OP_CLOSE, OP_OPEN = range(5)
OP_NAMES = ("nothing", "contract", "extend", "close", "open")


@dataclass(frozen=True)
class OpcodeConfig:
    """Bounds of op-code programs.

    Attributes:
        min_ops, max_ops: Program length bounds.
        min_duration, max_duration: Slot duration bounds [s].
    """

    min_ops: int = 2
    max_ops: int = 24
    min_duration: float = 0.05
    max_duration: float = 0.6

    def __post_init__(self) -> None:
        if not 1 <= self.min_ops <= self.max_ops:
            raise ValueError(f"OpcodeConfig: expected 1 <= min_ops <= max_ops, got {self.min_ops}, {self.max_ops}")
        if not 0 < self.min_duration <= self.max_duration:
            raise ValueError(
                f"OpcodeConfig: expected 0 < min_duration <= max_duration, got {self.min_duration}, {self.max_duration}"
            )


@dataclass(frozen=True)
class Op:
    """One time slot: apply ``kind`` to channel ``target`` at the slot's start, then hold for ``duration``.

    Attributes:
        kind: One of OP_NOTHING, OP_CONTRACT, OP_EXTEND (actuator ``target``), OP_CLOSE, OP_OPEN (claw ``target``).
        target: Actuator index (contract/extend) or claw index (close/open); 0 for nothing.
        magnitude: Command magnitude in [0, 1] (contract → -magnitude, extend → +magnitude).
        duration: Slot duration [s].
    """

    kind: int
    target: int
    magnitude: float
    duration: float


@dataclass(frozen=True)
class OpcodeProgram:
    """A looped sequence of op-codes (the seed's "sequence of commands").

    Commands persist until an op changes them; all start at 0 (relaxed muscles, open claws). The loop
    period is the sum of the slot durations.
    """

    ops: tuple[Op, ...]
    kind: str = field(default="opcodes", init=False)

    @property
    def period(self) -> float:
        return float(sum(op.duration for op in self.ops))

    def slot_starts(self) -> NDArray[np.float64]:
        d = np.array([op.duration for op in self.ops])
        return np.concatenate([[0.0], np.cumsum(d)[:-1]])

    def validate(self, actuator_count: int, claw_count: int, config: OpcodeConfig | None = None) -> None:
        config = config or OpcodeConfig()
        if not config.min_ops <= len(self.ops) <= config.max_ops:
            raise ValueError(f"opcodes: length: expected [{config.min_ops}, {config.max_ops}], got {len(self.ops)}")
        for k, op in enumerate(self.ops):
            limit = {OP_NOTHING: 1, OP_CONTRACT: actuator_count, OP_EXTEND: actuator_count}.get(op.kind, claw_count)
            if op.kind not in range(5):
                raise ValueError(f"opcodes: op {k}: kind: expected 0..4, got {op.kind!r}")
            if not 0 <= op.target < max(limit, 1) or (op.kind != OP_NOTHING and limit == 0):
                raise ValueError(f"opcodes: op {k}: target: expected [0, {limit - 1}], got {op.target!r}")
            if not (0.0 <= op.magnitude <= 1.0):
                raise ValueError(f"opcodes: op {k}: magnitude: expected [0, 1], got {op.magnitude!r}")
            if not (math.isfinite(op.duration) and op.duration > 0):
                raise ValueError(f"opcodes: op {k}: duration: expected a positive number [s], got {op.duration!r}")

    def apply(self, op: Op, commands: NDArray[np.float64], actuator_count: int) -> None:
        """Apply one op to a command vector in place."""
        if op.kind == OP_CONTRACT:
            commands[op.target] = -op.magnitude
        elif op.kind == OP_EXTEND:
            commands[op.target] = op.magnitude
        elif op.kind == OP_CLOSE:
            commands[actuator_count + op.target] = 1.0
        elif op.kind == OP_OPEN:
            commands[actuator_count + op.target] = -1.0

    def commands_at(self, t: float, actuator_count: int, claw_count: int) -> NDArray[np.float64]:
        """Reference: the command vector at time t [s], by replaying every op started at or before t."""
        commands = np.zeros(actuator_count + claw_count)
        starts, period = self.slot_starts(), self.period
        loops = int(t // period) + 1
        for loop in range(loops):
            for op, start in zip(self.ops, starts, strict=True):
                if loop * period + start <= t:
                    self.apply(op, commands, actuator_count)
        return commands

    def to_dict(self) -> dict:
        return {"kind": self.kind, "ops": [[o.kind, o.target, o.magnitude, o.duration] for o in self.ops]}

    @classmethod
    def from_dict(cls, d: dict) -> OpcodeProgram:
        return cls(tuple(Op(int(k), int(t), float(m), float(du)) for k, t, m, du in d["ops"]))

    @classmethod
    def random(
        cls, rng: np.random.Generator, actuator_count: int, claw_count: int, config: OpcodeConfig | None = None
    ) -> OpcodeProgram:
        config = config or OpcodeConfig()
        n = int(rng.integers(config.min_ops, config.max_ops + 1))
        return cls(tuple(random_op(rng, actuator_count, claw_count, config) for _ in range(n)))

    # Continuous parameters (magnitudes, durations) for NLopt/gradient refinement of a fixed structure.
    def parameters(self) -> NDArray[np.float64]:
        return np.array([v for o in self.ops for v in (o.magnitude, o.duration)])

    def with_parameters(self, x: NDArray[np.float64], config: OpcodeConfig | None = None) -> OpcodeProgram:
        config = config or OpcodeConfig()
        x = np.asarray(x, dtype=np.float64).reshape(-1, 2)
        mag = np.clip(x[:, 0], 0.0, 1.0)
        dur = np.clip(x[:, 1], config.min_duration, config.max_duration)
        return OpcodeProgram(
            tuple(Op(o.kind, o.target, float(m), float(d)) for o, m, d in zip(self.ops, mag, dur, strict=True))
        )


def random_op(rng: np.random.Generator, actuator_count: int, claw_count: int, config: OpcodeConfig) -> Op:
    """A uniformly random op valid for the given channel counts."""
    kinds = [OP_NOTHING]
    if actuator_count:
        kinds += [OP_CONTRACT, OP_EXTEND] * 2  # actuator ops dominate, as in the seed's alphabet
    if claw_count:
        kinds += [OP_CLOSE, OP_OPEN]
    kind = int(kinds[int(rng.integers(len(kinds)))])
    limit = {OP_NOTHING: 1, OP_CONTRACT: actuator_count, OP_EXTEND: actuator_count}.get(kind, claw_count)
    return Op(
        kind=kind,
        target=int(rng.integers(limit)),
        magnitude=float(rng.uniform(0.2, 1.0)),
        duration=float(rng.uniform(config.min_duration, config.max_duration)),
    )


# -- expression trees ----------------------------------------------------------------------------------
#: Terminals: name -> opcode. Sensors are per channel (LENGTH, CONTACT) or per body (HEIGHT, TILT).
TERMINALS = {"const": 0, "time": 1, "length": 2, "contact": 3, "height": 4, "tilt": 5}
#: Operators: name -> (opcode, arity).
OPERATORS = {
    "add": (10, 2),
    "sub": (11, 2),
    "mul": (12, 2),
    "div": (13, 2),
    "min": (14, 2),
    "max": (15, 2),
    "sin": (20, 1),
    "cos": (21, 1),
    "neg": (22, 1),
    "abs": (23, 1),
    "ifpos": (30, 3),
}
PROTECTED_DIV_EPS = 1.0e-3


@dataclass(frozen=True)
class TreeConfig:
    """Size limits of expression trees.

    Attributes:
        max_depth: Deepest allowed node (a lone terminal has depth 1).
        max_size: Most nodes per tree.
        init_depth: Depth of random initial trees (ramped half-and-half up to this).
        stack_size: Interpreter stack capacity (must be >= max_depth + 2).
    """

    max_depth: int = 6
    max_size: int = 40
    init_depth: int = 4
    stack_size: int = 16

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

    def depth(self) -> int:
        return 1 + max((c.depth() for c in self.children), default=0)

    def size(self) -> int:
        return 1 + sum(c.size() for c in self.children)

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
        code: list[tuple[int, float]] = []
        for c in self.children:
            code.extend(c.postfix())
        code.append((TERMINALS[self.op], self.value) if self.op in TERMINALS else (OPERATORS[self.op][0], 0.0))
        return code

    def to_list(self):
        if self.op == "const":
            return self.value
        if not self.children:
            return self.op
        return [self.op, *(c.to_list() for c in self.children)]

    @classmethod
    def from_list(cls, x) -> TreeNode:
        if isinstance(x, (int, float)) and not isinstance(x, bool):
            return cls("const", float(x))
        if isinstance(x, str):
            if x not in TERMINALS or x == "const":
                raise ValueError(f"tree: expected a terminal in {sorted(set(TERMINALS) - {'const'})}, got {x!r}")
            return cls(x)
        if not isinstance(x, list) or not x or x[0] not in OPERATORS:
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
class TreeProgram:
    """One expression tree per channel; a muscle's command is clip(tree, -1, 1), a claw closes when > 0."""

    trees: tuple[TreeNode, ...]
    kind: str = field(default="trees", init=False)

    def validate(self, channel_count: int, config: TreeConfig | None = None) -> None:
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

    @classmethod
    def from_dict(cls, d: dict) -> TreeProgram:
        return cls(tuple(TreeNode.from_list(t) for t in d["trees"]))

    @classmethod
    def random(cls, rng: np.random.Generator, channel_count: int, config: TreeConfig | None = None) -> TreeProgram:
        config = config or TreeConfig()
        return cls(tuple(random_tree(rng, config.init_depth, grow=bool(rng.integers(2))) for _ in range(channel_count)))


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
    weights = np.array([3.0, 3.0, 1.0, 1.0, 1.0, 1.0])
    name = names[int(rng.choice(len(names), p=weights / weights.sum()))]
    if name == "const":
        return TreeNode("const", float(np.round(rng.uniform(-4.0, 4.0), 3)))
    return TreeNode(name)


# -- periodic (CPG) ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CpgConfig:
    """Bounds of periodic controllers.

    Attributes:
        min_frequency, max_frequency: Oscillation frequency bounds [Hz].
        shared_frequency: One frequency for all channels (else one per channel).
    """

    min_frequency: float = 0.5
    max_frequency: float = 3.0
    shared_frequency: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.min_frequency <= self.max_frequency:
            raise ValueError(
                "CpgConfig: expected 0 < min_frequency <= max_frequency, "
                f"got {self.min_frequency}, {self.max_frequency}"
            )

    def dimension(self, channel_count: int) -> int:
        """Length of the unit-box genome vector."""
        return (1 if self.shared_frequency else channel_count) + 3 * channel_count


@dataclass(frozen=True)
class CpgProgram:
    """u_k(t) = offset_k + amplitude_k · sin(2π f_k t + phase_k), clipped to [-1, 1] (claws: closed if > 0).

    Attributes:
        frequency: [Hz], shape (channel_count,).
        amplitude: [-], shape (channel_count,).
        phase: [rad], shape (channel_count,).
        offset: [-], shape (channel_count,).
    """

    frequency: tuple[float, ...]
    amplitude: tuple[float, ...]
    phase: tuple[float, ...]
    offset: tuple[float, ...]
    kind: str = field(default="cpg", init=False)

    def commands_at(self, t: float) -> NDArray[np.float64]:
        f, a, p, o = (np.array(v) for v in (self.frequency, self.amplitude, self.phase, self.offset))
        return np.clip(o + a * np.sin(2.0 * np.pi * f * t + p), -1.0, 1.0)

    @classmethod
    def from_vector(cls, x: NDArray[np.float64], channel_count: int, config: CpgConfig | None = None) -> CpgProgram:
        """Decode a genome in the unit box [0, 1]^dimension (the shared continuous parameter space)."""
        config = config or CpgConfig()
        x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
        if x.shape != (config.dimension(channel_count),):
            raise ValueError(f"cpg: genome shape: expected ({config.dimension(channel_count)},), got {x.shape}")
        nf = 1 if config.shared_frequency else channel_count
        f = config.min_frequency + x[:nf] * (config.max_frequency - config.min_frequency)
        f = np.broadcast_to(f, (channel_count,))
        c = channel_count
        amp = x[nf : nf + c]
        phase = x[nf + c : nf + 2 * c] * 2.0 * np.pi
        offset = x[nf + 2 * c : nf + 3 * c] * 2.0 - 1.0
        return cls(*(tuple(float(v) for v in arr) for arr in (f, amp, phase, offset)))

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "frequency": list(self.frequency),
            "amplitude": list(self.amplitude),
            "phase": list(self.phase),
            "offset": list(self.offset),
        }

    @classmethod
    def from_dict(cls, d: dict) -> CpgProgram:
        return cls(*(tuple(float(v) for v in d[k]) for k in ("frequency", "amplitude", "phase", "offset")))


Program = OpcodeProgram | TreeProgram | CpgProgram


def program_to_dict(program: Program) -> dict:
    """JSON-ready form with a format version."""
    return {"format_version": CONTROLLER_FORMAT_VERSION, **program.to_dict()}


def program_from_dict(d: dict, *, source: str = "<dict>") -> Program:
    """Inverse of :func:`program_to_dict`; raises ``ValueError`` naming ``source`` when malformed."""
    if not isinstance(d, dict):
        raise ValueError(f"{source}: controller: expected a table, got {type(d).__name__}")
    if d.get("format_version") != CONTROLLER_FORMAT_VERSION:
        raise ValueError(
            f"{source}: controller.format_version: expected {CONTROLLER_FORMAT_VERSION}, "
            f"got {d.get('format_version')!r}"
        )
    kind = d.get("kind")
    try:
        if kind == "opcodes":
            return OpcodeProgram.from_dict(d)
        if kind == "trees":
            return TreeProgram.from_dict(d)
        if kind == "cpg":
            return CpgProgram.from_dict(d)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{source}: controller ({kind}): {exc}") from exc
    raise ValueError(f"{source}: controller.kind: expected one of {CONTROLLER_KINDS}, got {kind!r}")
