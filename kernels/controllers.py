"""Controller genomes ("brains"): op-code sequences, expression trees and periodic (CPG) controllers.

These are plain data with a JSON form and a plain-Python evaluation (the reference the device
interpreter in :mod:`crawlies.kernels.control` is tested against). Every controller writes one command
per *channel* of its creature: muscles, then actuated angular springs (commands in [-1, 1]), then claws
(closed when the command is > 0). See :mod:`crawlies.creatures.spec`.
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

#: Version 2 added the wave op-codes (7-entry op lists); version 1 files (4-entry ops only) still load.
CONTROLLER_FORMAT_VERSION = 2
READABLE_CONTROLLER_FORMAT_VERSIONS = (1, 2)
#: The controllers a run may evolve. ``gait`` (the gait-structured genome of :mod:`crawlies.optim.gait_genome`)
#: decodes to a CPG program, so the device runs it as ``cpg``.
CONTROLLER_KINDS = ("opcodes", "trees", "cpg", "gait")

# -- op-code sequences ---------------------------------------------------------------------------------
OP_NOTHING, OP_CONTRACT, OP_EXTEND, OP_CLOSE, OP_OPEN, OP_WAVE_CONTRACT, OP_WAVE_EXTEND = range(7)
OP_NAMES = ("nothing", "contract", "extend", "close", "open", "wave-contract", "wave-extend")
OP_KIND_COUNT = len(OP_NAMES)
WAVE_KINDS = (OP_WAVE_CONTRACT, OP_WAVE_EXTEND)
ACTUATOR_KINDS = (OP_CONTRACT, OP_EXTEND, *WAVE_KINDS)


@dataclass(frozen=True)
class OpcodeConfig:
    """Bounds of op-code programs.

    The defaults favour short, fast loops (8 slots of at most 0.3 s): the gaits evolved within the default
    budget cycle at about 2–5 Hz, and long slow programs were where op-code evolution used to stall
    (benchmarks/evolve/summary.md).

    Attributes:
        min_ops, max_ops: Program length bounds.
        min_duration, max_duration: Slot duration bounds [s].
        wave_weight: Relative odds of each wave kind (contract, extend) among random ops, against 2 for
            each single-muscle kind and 1 for nothing; 0 disables wave ops.
        max_shift: Largest |shift| of a wave op [slots].
        max_hold: Largest hold of a wave op [slots] (applied modulo the program length).
    """

    min_ops: int = 2
    max_ops: int = 8
    min_duration: float = 0.03
    max_duration: float = 0.3
    wave_weight: float = 2.0
    max_shift: int = 2
    max_hold: int = 12

    def __post_init__(self) -> None:
        if not 1 <= self.min_ops <= self.max_ops:
            raise ValueError(f"OpcodeConfig: expected 1 <= min_ops <= max_ops, got {self.min_ops}, {self.max_ops}")
        if not 0 < self.min_duration <= self.max_duration:
            raise ValueError(
                f"OpcodeConfig: expected 0 < min_duration <= max_duration, got {self.min_duration}, {self.max_duration}"
            )
        if not (isinstance(self.wave_weight, (int, float)) and self.wave_weight >= 0):
            raise ValueError(f"OpcodeConfig.wave_weight: expected a number >= 0, got {self.wave_weight!r}")
        for name in ("max_shift", "max_hold"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"OpcodeConfig.{name}: expected an integer >= 0, got {v!r}")


@dataclass(frozen=True)
class Op:
    """One time slot: apply ``kind`` to channel ``target`` at the slot's start, then hold for ``duration``.

    A wave op (OP_WAVE_CONTRACT / OP_WAVE_EXTEND) addresses a group of actuators instead of one: the
    ``count`` actuators ``(target + k · stride) mod actuator_count`` for k = 0 … count − 1, member k
    written at the start of slot ``s_k = (i + k · shift) mod n`` of every loop (i: this op's slot, n: the
    program's length). ``shift`` 0 sets the whole group at once (a symmetric pair, a rail, every leg's
    same muscle); ``shift`` ±1, ±2 writes a phase-shifted copy of the command along the group, one
    member per slot — a travelling wave of contraction along a chain in one op. With ``hold`` > 0 each
    member is also written the opposite command at slot ``(s_k + hold) mod n`` (its antagonist phase),
    so one op is a whole contract/extend cycle of every member.

    Attributes:
        kind: One of OP_NOTHING, OP_CONTRACT, OP_EXTEND (actuator ``target``), OP_CLOSE, OP_OPEN (claw
            ``target``), OP_WAVE_CONTRACT, OP_WAVE_EXTEND (actuator group from ``target``).
        target: Actuator index (contract/extend, first wave member) or claw index (close/open); 0 for nothing.
        magnitude: Command magnitude in [0, 1] (contract → -magnitude, extend → +magnitude).
        duration: Slot duration [s].
        stride: Wave ops: index step between group members (>= 1); 1 for the other kinds.
        count: Wave ops: group size in [1, actuator_count]; 1 for the other kinds.
        shift: Wave ops: slots between consecutive members' writes (may be negative); 0 for the other kinds.
        hold: Wave ops: slots from a member's write to its opposite write (0: none); 0 for the other kinds.
    """

    kind: int
    target: int
    magnitude: float
    duration: float
    stride: int = 1
    count: int = 1
    shift: int = 0
    hold: int = 0

    def writes(self, slot: int, slot_count: int, actuator_count: int) -> list[tuple[int, int, float]]:
        """(slot, channel, command) writes of this op when it sits at ``slot`` of a ``slot_count``-op program."""
        if self.kind in (OP_CONTRACT, OP_EXTEND):
            return [(slot, self.target, -self.magnitude if self.kind == OP_CONTRACT else self.magnitude)]
        if self.kind in (OP_CLOSE, OP_OPEN):
            return [(slot, actuator_count + self.target, 1.0 if self.kind == OP_CLOSE else -1.0)]
        if self.kind in WAVE_KINDS:
            u = -self.magnitude if self.kind == OP_WAVE_CONTRACT else self.magnitude
            out = []
            for k in range(self.count):
                at, channel = (slot + k * self.shift) % slot_count, (self.target + k * self.stride) % actuator_count
                out.append((at, channel, u))
                if self.hold:
                    out.append(((at + self.hold) % slot_count, channel, -u))
            return out
        return []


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
        # Left to right, as np.cumsum adds the slot starts and the device compiler the period. Not sum(): from
        # Python 3.12 it adds floats with compensation, which can differ in the last bit (and did).
        t = 0.0
        for op in self.ops:
            t += op.duration
        return float(t)

    def slot_starts(self) -> NDArray[np.float64]:
        d = np.array([op.duration for op in self.ops])
        return np.concatenate([[0.0], np.cumsum(d)[:-1]])

    def validate(self, actuator_count: int, claw_count: int, config: OpcodeConfig | None = None) -> None:
        config = config or OpcodeConfig()
        if not config.min_ops <= len(self.ops) <= config.max_ops:
            raise ValueError(f"opcodes: length: expected [{config.min_ops}, {config.max_ops}], got {len(self.ops)}")
        for k, op in enumerate(self.ops):
            if op.kind not in range(OP_KIND_COUNT):
                raise ValueError(f"opcodes: op {k}: kind: expected 0..{OP_KIND_COUNT - 1}, got {op.kind!r}")
            limit = 1 if op.kind == OP_NOTHING else actuator_count if op.kind in ACTUATOR_KINDS else claw_count
            if not 0 <= op.target < max(limit, 1) or (op.kind != OP_NOTHING and limit == 0):
                raise ValueError(f"opcodes: op {k}: target: expected [0, {limit - 1}], got {op.target!r}")
            if not (0.0 <= op.magnitude <= 1.0):
                raise ValueError(f"opcodes: op {k}: magnitude: expected [0, 1], got {op.magnitude!r}")
            if not (math.isfinite(op.duration) and op.duration > 0):
                raise ValueError(f"opcodes: op {k}: duration: expected a positive number [s], got {op.duration!r}")
            _validate_group(k, op, actuator_count, config)

    def slot_writes(self, actuator_count: int) -> list[list[tuple[int, float]]]:
        """Per slot, the (channel, command) writes applied at its start, in op order (then member order)."""
        n = len(self.ops)
        out: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        for i, op in enumerate(self.ops):
            for slot, channel, u in op.writes(i, n, actuator_count):
                out[slot].append((channel, u))
        return out

    def commands_at(self, t: float, actuator_count: int, claw_count: int) -> NDArray[np.float64]:
        """Reference: the command vector at time t [s], by replaying every write of every slot started at or
        before t (every loop writes the same slots)."""
        commands = np.zeros(actuator_count + claw_count)
        starts, period = self.slot_starts(), self.period
        writes = self.slot_writes(actuator_count)
        loops = int(t // period) + 1
        for loop in range(loops):
            for slot_writes, start in zip(writes, starts, strict=True):
                if loop * period + start <= t:
                    for channel, u in slot_writes:
                        commands[channel] = u
        return commands

    def to_dict(self) -> dict:
        return {"kind": self.kind, "ops": [_op_to_list(o) for o in self.ops]}

    def json_form(self) -> dict:
        """The JSON-ready form checkpoints encode: :meth:`to_dict` (cheap for op-codes; see
        :meth:`TreeProgram.json_form`)."""
        return self.to_dict()

    @classmethod
    def from_dict(cls, d: dict, *, format_version: int = CONTROLLER_FORMAT_VERSION) -> OpcodeProgram:
        """Read ``{"ops": [[kind, target, magnitude, duration(, stride, count, shift, hold)], ...]}``; format
        version 1 knows only the 4-entry form."""
        lengths = (4,) if format_version == 1 else (4, 8)
        ops = []
        for k, entry in enumerate(d["ops"]):
            if not isinstance(entry, (list, tuple)) or len(entry) not in lengths:
                raise ValueError(f"op {k}: expected a list of {' or '.join(map(str, lengths))} numbers, got {entry!r}")
            kind, target, magnitude, duration, *group = entry
            ints = [int(v) for v in group]
            ops.append(Op(int(kind), int(target), float(magnitude), float(duration), *ints))
        return cls(tuple(ops))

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
            tuple(replace(o, magnitude=float(m), duration=float(d)) for o, m, d in zip(self.ops, mag, dur, strict=True))
        )


def _op_to_list(op: Op) -> list:
    if op.kind in WAVE_KINDS:
        return [op.kind, op.target, op.magnitude, op.duration, op.stride, op.count, op.shift, op.hold]
    return [op.kind, op.target, op.magnitude, op.duration]


def _validate_group(k: int, op: Op, actuator_count: int, config: OpcodeConfig) -> None:
    """Wave ops: stride >= 1, count in [1, actuator_count], |shift| <= max_shift, hold in [0, max_hold];
    other kinds: the defaults."""
    if op.kind not in WAVE_KINDS:
        if (op.stride, op.count, op.shift, op.hold) != (1, 1, 0, 0):
            raise ValueError(
                f"opcodes: op {k}: stride, count, shift, hold: expected 1, 1, 0, 0 for a {OP_NAMES[op.kind]} op, "
                f"got {op.stride!r}, {op.count!r}, {op.shift!r}, {op.hold!r}"
            )
        return
    if op.stride < 1:
        raise ValueError(f"opcodes: op {k}: stride: expected >= 1, got {op.stride!r}")
    if not 1 <= op.count <= actuator_count:
        raise ValueError(f"opcodes: op {k}: count: expected [1, {actuator_count}], got {op.count!r}")
    if abs(op.shift) > config.max_shift:
        raise ValueError(
            f"opcodes: op {k}: shift: expected [-{config.max_shift}, {config.max_shift}], got {op.shift!r}"
        )
    if not 0 <= op.hold <= config.max_hold:
        raise ValueError(f"opcodes: op {k}: hold: expected [0, {config.max_hold}], got {op.hold!r}")


def wave_strides(actuator_count: int) -> list[int]:
    """Strides a random wave op draws from: the proper divisors of the actuator count (1 for a single one).

    A creature built of repeated units (cells, arms, legs) numbers its actuators unit by unit, so a divisor
    stride addresses the same actuator of every unit — a rail, one muscle per arm — and stride 1 runs
    along the whole body. Nothing about the creature beyond its actuator count is used.
    """
    return [d for d in range(1, actuator_count) if actuator_count % d == 0] or [1]


def random_group(rng: np.random.Generator, actuator_count: int, config: OpcodeConfig) -> tuple[int, int, int, int]:
    """(stride, count, shift, hold) of a random wave op: a divisor stride; half the time the whole chain
    (actuator_count / stride members), else a uniform size; a uniform shift in [-max_shift, max_shift] and
    hold in [0, max_hold]."""
    strides = wave_strides(actuator_count)
    stride = int(strides[int(rng.integers(len(strides)))])
    chain = max(1, actuator_count // stride)
    count = chain if rng.random() < 0.5 else int(rng.integers(1, chain + 1))
    shift = int(rng.integers(-config.max_shift, config.max_shift + 1))
    hold = int(rng.integers(config.max_hold + 1))
    return stride, count, shift, hold


@functools.lru_cache(maxsize=256)
def _cumulative(weights: tuple[float, ...]) -> tuple[float, ...]:
    # Computed as Generator.choice computes it: p = w / sum(w), cdf = cumsum(p) / cdf[-1].
    w = np.asarray(weights, dtype=np.float64)
    cdf = (w / w.sum()).cumsum()
    cdf /= cdf[-1]
    return tuple(cdf.tolist())


def weighted_index(rng: np.random.Generator, weights) -> int:
    """Index i with probability weights[i] / Σ weights: the very draw of ``rng.choice(len(weights),
    p=weights / Σ weights)`` (one ``rng.random()`` against the same cumulative table, so the random
    stream and every evolved result are unchanged) at a fraction of its cost (~1 µs instead of ~15 µs).
    """
    key = weights if type(weights) is tuple else tuple(float(x) for x in weights)
    return bisect.bisect_right(_cumulative(key), rng.random())


@functools.lru_cache(maxsize=256)
def _op_kinds(actuator_count: int, claw_count: int, wave_weight: float) -> tuple[tuple[int, ...], tuple[float, ...]]:
    """(kinds, relative odds) :func:`random_op` draws from for these channel counts."""
    kinds, weights = [OP_NOTHING], [1.0]
    if actuator_count:
        kinds += [OP_CONTRACT, OP_EXTEND]  # actuator ops dominate, as in the seed's alphabet
        weights += [2.0, 2.0]
        if wave_weight > 0 and actuator_count > 1:
            kinds += list(WAVE_KINDS)
            weights += [float(wave_weight)] * 2
    if claw_count:
        kinds += [OP_CLOSE, OP_OPEN]
        weights += [1.0, 1.0]
    return tuple(kinds), tuple(weights)


def random_op(rng: np.random.Generator, actuator_count: int, claw_count: int, config: OpcodeConfig) -> Op:
    """A random op valid for the given channel counts."""
    kinds, weights = _op_kinds(actuator_count, claw_count, float(config.wave_weight))
    kind = int(kinds[weighted_index(rng, weights)])
    limit = 1 if kind == OP_NOTHING else actuator_count if kind in ACTUATOR_KINDS else claw_count
    group = random_group(rng, actuator_count, config) if kind in WAVE_KINDS else (1, 1, 0, 0)
    return Op(
        kind,
        int(rng.integers(limit)),
        float(rng.uniform(0.2, 1.0)),
        float(rng.uniform(config.min_duration, config.max_duration)),
        *group,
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


def check_sigma(sigma: float) -> None:
    """``ValueError`` unless ``sigma``, a relative nudge size, is a finite number >= 0."""
    if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma: expected a finite relative size >= 0, got {sigma!r}")


def perturb_program(program: Program, rng: np.random.Generator, sigma: float) -> Program:
    """A copy of ``program`` with every continuous parameter nudged by relative noise of ``sigma``.

    The robustness probe of :func:`crawlies.replay`: a gait whose distance changes a lot under a nudge of,
    say, 1e-6 rides on chaotic contact dynamics rather than on a pattern. Op-codes: magnitude and duration
    × (1 + N(0, sigma²)), the magnitude clipped to [0, 1]; trees: each constant × (1 + N(0, sigma²)); CPG:
    frequency, amplitude × (1 + N(0, sigma²)), phase and offset + N(0, sigma²). The structure (op kinds,
    targets, tree shapes) is kept. ``sigma`` 0 returns an equal program.
    """
    check_sigma(sigma)

    def nudge(x: float) -> float:
        return float(x * (1.0 + sigma * rng.normal()))

    if isinstance(program, OpcodeProgram):
        return OpcodeProgram(tuple(
            replace(op, magnitude=min(1.0, max(0.0, nudge(op.magnitude))), duration=max(1e-9, nudge(op.duration)))
            for op in program.ops
        ))
    if isinstance(program, TreeProgram):
        def walk(node: TreeNode) -> TreeNode:
            if node.op == "const":
                return TreeNode("const", nudge(node.value))
            return replace(node, children=tuple(walk(c) for c in node.children)) if node.children else node

        return TreeProgram(tuple(walk(t) for t in program.trees))
    n = len(program.amplitude)
    return CpgProgram(
        tuple(max(1e-9, nudge(f)) for f in program.frequency),
        tuple(nudge(a) for a in program.amplitude),
        tuple(float(p + sigma * v) for p, v in zip(program.phase, rng.normal(size=n), strict=True)),
        tuple(float(o + sigma * v) for o, v in zip(program.offset, rng.normal(size=n), strict=True)),
    )


#: Seed of :func:`perturbed_copies`: ``crawlies replay --perturb`` and ``crawlies compare``'s re-scoring of a
#: best genome draw the same copies, so their numbers agree.
PERTURB_SEED = 0


def perturbed_copies(program: Program, copies: int, sigma: float, *, seed: int = PERTURB_SEED) -> list[Program]:
    """``copies`` nudged copies of ``program`` (:func:`perturb_program`, one generator seeded ``seed``): the
    robustness probe's batch (:data:`PERTURB_SEED`), or a robust task's
    (:data:`~crawlies.kernels.tasks.ROBUST_SEED`)."""
    rng = np.random.default_rng(seed)
    return [perturb_program(program, rng, sigma) for _ in range(copies)]


def program_to_dict(program: Program) -> dict:
    """JSON-ready form with a format version."""
    return {"format_version": CONTROLLER_FORMAT_VERSION, **program.to_dict()}


def program_from_dict(d: dict, *, source: str = "<dict>") -> Program:
    """Inverse of :func:`program_to_dict`; raises ``ValueError`` naming ``source`` when malformed."""
    if not isinstance(d, dict):
        raise ValueError(f"{source}: controller: expected a table, got {type(d).__name__}")
    version = d.get("format_version")
    if isinstance(version, bool) or version not in READABLE_CONTROLLER_FORMAT_VERSIONS:
        raise ValueError(
            f"{source}: controller.format_version: expected one of {READABLE_CONTROLLER_FORMAT_VERSIONS}, "
            f"got {version!r}"
        )
    kind = d.get("kind")
    try:
        if kind == "opcodes":
            return OpcodeProgram.from_dict(d, format_version=version)
        if kind == "trees":
            return TreeProgram.from_dict(d)
        if kind == "cpg":
            return CpgProgram.from_dict(d)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{source}: controller ({kind}): {exc}") from exc
    raise ValueError(f"{source}: controller.kind: expected one of {CONTROLLER_KINDS}, got {kind!r}")
