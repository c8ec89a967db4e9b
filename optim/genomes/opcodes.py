"""Op-code sequences: a looped list of time slots, each applying one op-code (contract or extend a muscle, a
wave along a group of actuators, open or close a claw, nothing).

Plain data with a JSON form and a plain-Python evaluation (:meth:`OpcodeProgram.commands_at`, the reference
the device tables of :mod:`crawlies.kernels.opcode_compile` are tested against); the instruction numbers are
the device's (:mod:`crawlies.kernels.programs`). Also the chain rule from the device arrays' gradients to a
program's continuous parameters (:func:`opcode_parameter_gradient`):

- a table entry is ±magnitude of the op whose write last set its channel (or a claw's constant ±1),
  replayed from the ops' own writes (``Op.writes``: a wave op writes each group member, possibly in
  other slots, and with ``hold`` the opposite command later), so d/d magnitude_j sums the entries op j
  is the source of, with their signs;
- slot start k is Σ_{j<k} duration_j and the period is Σ_j duration_j.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.programs import (
    ACTUATOR_KINDS,
    OP_CLOSE,
    OP_CONTRACT,
    OP_EXTEND,
    OP_KIND_COUNT,
    OP_NAMES,
    OP_NOTHING,
    OP_OPEN,
    OP_WAVE_CONTRACT,
    WAVE_KINDS,
    OpcodeLimits,
)
from crawlies.optim.genomes.common import CONTROLLER_FORMAT_VERSION, Perturbable, weighted_index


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
class OpcodeProgram(Perturbable):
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

    def validate(
        self, actuator_count: int, claw_count: int, config: OpcodeConfig | OpcodeLimits | None = None
    ) -> None:
        """``ValueError`` naming the first bad op and field unless the program fits the channel counts and
        ``config``'s bounds (the genome's :class:`OpcodeConfig`, or the device compile's looser limits)."""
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

    def perturbed(self, rng: np.random.Generator, sigma: float) -> OpcodeProgram:
        """Magnitude and duration × (1 + N(0, sigma²)), the magnitude clipped to [0, 1] (see
        :meth:`~crawlies.optim.genomes.common.Perturbable.perturbed`)."""

        def nudge(x: float) -> float:
            return float(x * (1.0 + sigma * rng.normal()))

        return OpcodeProgram(tuple(
            replace(op, magnitude=min(1.0, max(0.0, nudge(op.magnitude))), duration=max(1e-9, nudge(op.duration)))
            for op in self.ops
        ))

    def parameter_gradient(
        self, device_gradient: Mapping[str, NDArray[np.float64]], creature: CreatureSpec
    ) -> NDArray[np.float64]:
        """d fitness / d :meth:`parameters` from the gradients of this world's slice of the compiled op-code
        arrays (``op_first``, ``op_steady``: shape (slots, channels); ``op_slot_start``: (slots,);
        ``op_period``: (1,)); see :func:`opcode_parameter_gradient`."""
        g = device_gradient
        tables = np.stack([g["op_first"], g["op_steady"]])
        return opcode_parameter_gradient(self, creature.actuator_count, len(creature.claws), tables,
                                         g["op_slot_start"], float(g["op_period"][0]))


def _op_to_list(op: Op) -> list:
    if op.kind in WAVE_KINDS:
        return [op.kind, op.target, op.magnitude, op.duration, op.stride, op.count, op.shift, op.hold]
    return [op.kind, op.target, op.magnitude, op.duration]


def _validate_group(k: int, op: Op, actuator_count: int, config: OpcodeConfig | OpcodeLimits) -> None:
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


# -- gradients ----------------------------------------------------------------------------------------
def opcode_table_sources(
    program: OpcodeProgram, actuator_count: int, claw_count: int
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Where each entry of the (first-loop; later-loop) tables comes from, stacked as shape (2, slots, channels).

    Returns:
        source: Index of the op whose magnitude the entry is (-1: a constant).
        sign: -1 or +1 for op-sourced entries (the sign of the write: a contract write is -magnitude, an
            extend write +magnitude, a wave op's antagonist write the opposite of its member's write), else 0.
        constant: The value of constant entries (claws ±1, untouched channels 0).

    The tables of :func:`crawlies.kernels.opcode_compile.opcode_tables` are ``sign · magnitude[source] + constant``.
    The writes are replayed exactly as ``opcode_tables`` replays them (``OpcodeProgram.slot_writes``: per
    slot, in op order, then member order; the last write to a channel wins), so a wave op is the source of
    every member entry it writes, in its own slot or in the slots its shift and hold send the writes to.
    """
    n_ch = actuator_count + claw_count
    n = len(program.ops)
    # Per slot, (channel, source op, sign, constant) in the order slot_writes applies them.
    writes: list[list[tuple[int, int, float, float]]] = [[] for _ in range(n)]
    for i, op in enumerate(program.ops):
        # The writes of the op at magnitude 1 are the signs d u / d magnitude (contract -1, extend +1, a wave
        # op's antagonist write flipped), in the same slots and order as at any magnitude.
        for slot, channel, u in replace(op, magnitude=1.0).writes(i, n, actuator_count):
            if channel >= actuator_count:  # claws: a constant ±1, whatever the magnitude
                writes[slot].append((channel, -1, 0.0, float(u)))
            else:
                writes[slot].append((channel, i, float(u), 0.0))
    source = np.full((2, n, n_ch), -1, dtype=np.int64)
    sign = np.zeros((2, n, n_ch))
    constant = np.zeros((2, n, n_ch))
    cur_src, cur_sign, cur_const = np.full(n_ch, -1), np.zeros(n_ch), np.zeros(n_ch)
    for loop in range(2):
        for k in range(n):
            for channel, src, sgn, const in writes[k]:
                cur_src[channel], cur_sign[channel], cur_const[channel] = src, sgn, const
            source[loop, k], sign[loop, k], constant[loop, k] = cur_src, cur_sign, cur_const
    return source, sign, constant


def opcode_parameter_gradient(
    program: OpcodeProgram,
    actuator_count: int,
    claw_count: int,
    d_tables: NDArray[np.float64],
    d_slot_start: NDArray[np.float64],
    d_period: float,
) -> NDArray[np.float64]:
    """d fitness / d ``program.parameters()`` (magnitude, duration per op) from the device-array gradients.

    Args:
        d_tables: d fitness / d (first-loop, later-loop) table entries, shape (2, slots, channels).
        d_slot_start: d fitness / d slot start [1/s], shape (slots,).
        d_period: d fitness / d loop period [1/s].
    """
    source, sign, _ = opcode_table_sources(program, actuator_count, claw_count)
    n = len(program.ops)
    d_magnitude = np.zeros(n)
    used = source >= 0
    np.add.at(d_magnitude, source[used], (sign * d_tables)[used])
    # start_k depends on every earlier duration: d/d duration_j = Σ_{k > j} d/d start_k (+ the period's).
    later_starts = np.concatenate([np.cumsum(d_slot_start[::-1])[::-1][1:], [0.0]])
    d_duration = later_starts + d_period
    return np.stack([d_magnitude, d_duration], axis=1).ravel()
