"""Op-code programs to the command tables the device reads (the host half of op-code compilation).

A program's commands change only at slot starts, so the device needs, per world, the slot starts, the loop
period and two (slot, channel) tables: the commands after each slot's writes in the first loop, which starts
from zeros, and in every later loop, which starts from the end of the previous one. :func:`opcode_batch_arrays`
builds them for a whole batch in NumPy; :func:`opcode_loop_arrays`, one program at a time, is its reference.
Programs are read through :class:`~crawlies.kernels.programs.OpcodeSequence`.
"""

from __future__ import annotations

import itertools
import operator
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.programs import (
    DEVICE_OPCODE_LIMITS,
    OP_CLOSE,
    OP_CONTRACT,
    OP_EXTEND,
    OP_KIND_COUNT,
    OP_NOTHING,
    OP_OPEN,
    OP_WAVE_CONTRACT,
    OP_WAVE_EXTEND,
    OpcodeSequence,
)

#: Getters of the op fields :func:`opcode_batch_arrays` reads.
_OP_FIELDS = tuple(
    map(operator.attrgetter, ("kind", "target", "magnitude", "duration", "stride", "count", "shift", "hold"))
)
#: Largest dense (world, slot, channel) table :func:`opcode_batch_arrays` builds before leaving it to the loop.
_DENSE_LIMIT = 2**25
#: Most slots :func:`opcode_batch_arrays` forward-fills one at a time (beyond, a fixed number of NumPy calls).
_FILL_LOOP_SLOTS = 64


def opcode_tables(prog: OpcodeSequence, actuator_count: int, claw_count: int) -> tuple[np.ndarray, np.ndarray]:
    """(first-loop, later-loop) command tables of shape (slot_count, channel_count).

    Row k holds the commands after slot k's writes (``slot_writes``: single ops write at
    their own slot, wave ops one member per slot along the group). The first loop starts from zeros; every
    later loop from the end of the previous one, which is the same state each time (writes only set).
    """
    n_ch = actuator_count + claw_count
    cmd = np.zeros(n_ch)
    writes = prog.slot_writes(actuator_count)
    first = np.zeros((len(prog.ops), n_ch))
    for k, slot_writes in enumerate(writes):
        for channel, u in slot_writes:
            cmd[channel] = u
        first[k] = cmd
    steady = np.zeros_like(first)
    for k, slot_writes in enumerate(writes):
        for channel, u in slot_writes:
            cmd[channel] = u
        steady[k] = cmd
    return first, steady


def opcode_loop_arrays(programs: Sequence[OpcodeSequence], specs: Sequence[CreatureSpec]) -> tuple[np.ndarray, ...]:
    """(slot counts, periods, slot starts, first-loop tables, later-loop tables) of a batch, flattened in
    world order, one program at a time: the reference :func:`opcode_batch_arrays` is tested against."""
    counts, period, starts, first, steady = [], [], [], [], []
    for w, (prog, spec) in enumerate(zip(programs, specs, strict=True)):
        _validate_world(w, prog, spec.actuator_count, len(spec.claws))
        f, s = opcode_tables(prog, spec.actuator_count, len(spec.claws))
        counts.append(len(prog.ops))
        period.append(prog.period)
        starts.append(prog.slot_starts())
        first.append(f.ravel())
        steady.append(s.ravel())
    return (np.array(counts, dtype=np.int64), np.array(period), np.concatenate(starts), np.concatenate(first),
            np.concatenate(steady))


def _validate_world(w: int, prog: OpcodeSequence, actuator_count: int, claw_count: int) -> None:
    try:
        prog.validate(actuator_count, claw_count, DEVICE_OPCODE_LIMITS)
    except ValueError as exc:
        raise ValueError(f"world {w}: {exc}") from exc


def opcode_batch_arrays(programs: Sequence[OpcodeSequence], actuators: np.ndarray, claws: np.ndarray):
    """:func:`opcode_loop_arrays` for a whole batch in NumPy (a GA generation of 4,096 programs spent ~0.15 s in
    the per-program loop): the same validation (a bad program is reported by its own ``validate``'s
    message) and bit-identical arrays. ``None`` when the dense (world, slot, channel) tables would
    exceed :data:`_DENSE_LIMIT` entries."""
    counts = np.fromiter((len(p.ops) for p in programs), dtype=np.int64, count=len(programs))
    channels = actuators + claws
    slots, width = int(counts.max(initial=0)), int(channels.max(initial=0))
    config = DEVICE_OPCODE_LIMITS
    if (len(programs) == 0 or counts.min() < config.min_ops or slots > config.max_ops
            or len(programs) * slots * max(width, 1) > _DENSE_LIMIT):
        return None  # the loop reports bad lengths
    ops = _BatchOps.of(programs, counts, actuators, claws)
    _check_batch(ops, programs, actuators, claws)
    first, steady = _command_tables(ops, counts, slots, width)
    rows = np.arange(slots)[None, :] < counts[:, None]
    keep = rows[:, :, None] & (np.arange(width)[None, None, :] < channels[:, None, None])
    starts, period = _slot_timing(ops.duration, counts, rows)
    return counts, period, starts, first[keep], steady[keep]


@dataclass(frozen=True)
class _BatchOps:
    """Every op of a batch flattened in world order: one array per op field (float64 for kind, target,
    magnitude, duration; int64 for the wave group's), and each op's world, slot and world facts."""

    kind: np.ndarray
    target: np.ndarray
    magnitude: np.ndarray
    duration: np.ndarray  # [s]
    stride: np.ndarray
    count: np.ndarray
    shift: np.ndarray
    hold: np.ndarray
    world: np.ndarray
    slot: np.ndarray
    slot_count: np.ndarray  # of the op's program
    actuator_count: np.ndarray  # of the op's world
    claw_count: np.ndarray  # of the op's world

    @classmethod
    def of(cls, programs: Sequence[OpcodeSequence], counts: np.ndarray, actuators: np.ndarray,
           claws: np.ndarray) -> _BatchOps:
        flat = list(itertools.chain.from_iterable(p.ops for p in programs))
        # One array per field (faster than one tuple per op through a single np.fromiter).
        kind, target, magnitude, duration, *group = (
            np.fromiter(map(get, flat), dtype=np.float64, count=len(flat)) for get in _OP_FIELDS)
        stride, count, shift, hold = (x.astype(np.int64) for x in group)
        world = np.repeat(np.arange(len(programs)), counts)
        slot = np.arange(len(flat)) - np.repeat(np.cumsum(counts) - counts, counts)
        return cls(kind, target, magnitude, duration, stride, count, shift, hold, world, slot, counts[world],
                   actuators[world], claws[world])

    @property
    def wave(self) -> np.ndarray:
        return (self.kind == OP_WAVE_CONTRACT) | (self.kind == OP_WAVE_EXTEND)


def _check_batch(ops: _BatchOps, programs: Sequence[OpcodeSequence], actuators: np.ndarray,
                 claws: np.ndarray) -> None:
    """Validation: any doubt goes to the program's own validate(), which names the first bad op.

    Raises:
        ValueError: a bad program (its world's and its own ``validate``'s message).
    """
    config = DEVICE_OPCODE_LIMITS
    kind, target, a, wave = ops.kind, ops.target, ops.actuator_count, ops.wave
    stride, count, shift, hold = ops.stride, ops.count, ops.shift, ops.hold
    actuated = (kind == OP_CONTRACT) | (kind == OP_EXTEND) | wave
    limit = np.where(kind == OP_NOTHING, 1, np.where(actuated, a, ops.claw_count))
    ok = (np.isin(kind, np.arange(OP_KIND_COUNT)) & (target >= 0) & (target < np.maximum(limit, 1))
          & ((kind == OP_NOTHING) | (limit > 0)) & (ops.magnitude >= 0.0) & (ops.magnitude <= 1.0)
          & np.isfinite(ops.duration) & (ops.duration > 0.0))
    ok &= np.where(wave, (stride >= 1) & (count >= 1) & (count <= a) & (np.abs(shift) <= config.max_shift)
                   & (hold >= 0) & (hold <= config.max_hold),
                   (stride == 1) & (count == 1) & (shift == 0) & (hold == 0))
    if not ok.all():
        for w in np.unique(ops.world[~ok]):
            _validate_world(int(w), programs[w], int(actuators[w]), int(claws[w]))
        raise AssertionError("opcodes: the batch validation and the program's validate disagree")


def _last_writes(ops: _BatchOps, slots: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(flat (world, slot, channel) index, command) of the last write to each entry a slot writes.

    Writes come in the order the programs' slot_writes apply them: by op, then member (and its antagonist).
    """
    wave = ops.wave
    members = np.where(wave, ops.count * np.where(ops.hold > 0, 2, 1), np.where(ops.kind == OP_NOTHING, 0, 1))
    e = np.repeat(np.arange(len(ops.kind)), members)
    j = np.arange(len(e)) - np.repeat(np.cumsum(members) - members, members)
    ke, me, ne, we, ae = ops.kind[e], ops.magnitude[e], ops.slot_count[e], wave[e], ops.actuator_count[e]
    held = we & (ops.hold[e] > 0)
    member, antagonist = np.where(held, j // 2, j), held & (j % 2 == 1)
    claw_op = (ke == OP_CLOSE) | (ke == OP_OPEN)
    # contract: -magnitude, extend: +magnitude (waves alike), close: +1, open: -1; antagonists the opposite.
    u = np.where((ke == OP_CONTRACT) | (ke == OP_WAVE_CONTRACT), -me, me)
    u = np.where(claw_op, np.where(ke == OP_CLOSE, 1.0, -1.0), u)
    u = np.where(antagonist, -u, u)
    at = (ops.slot[e] + member * ops.shift[e]) % ne
    at = np.where(antagonist, (at + ops.hold[e]) % ne, at)
    t = ops.target[e].astype(np.int64)
    channel = np.where(we, (t + member * ops.stride[e]) % np.maximum(ae, 1), np.where(claw_op, ae + t, t))
    # The last write of each (world, slot, channel) wins: stable sort by that key keeps write order.
    key = (ops.world[e] * slots + at) * width + channel
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    last = np.ones(len(order), dtype=bool)
    last[:-1] = sorted_key[1:] != sorted_key[:-1]
    return sorted_key[last], u[order][last]


def _command_tables(ops: _BatchOps, counts: np.ndarray, slots: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The dense (first-loop, later-loop) tables, shape (world_count, slots, width), padding included."""
    index, command = _last_writes(ops, slots, width)
    first = np.full((len(counts), slots, width), np.nan)  # NaN: not written in this slot (a write is never NaN)
    first.reshape(-1)[index] = command
    # Commands persist: each slot's row is the latest write at or before it (first loop from zeros; later
    # loops from the end of the previous loop, the end state of the first).
    if slots <= _FILL_LOOP_SLOTS:  # a forward fill, slot by slot
        for s in range(1, slots):
            row = first[:, s]
            np.copyto(row, first[:, s - 1], where=np.isnan(row))
        unwritten = np.isnan(first)  # not written at or before this slot
    else:  # the same in a fixed number of NumPy calls
        written = np.where(np.isnan(first), -1, np.arange(slots)[None, :, None])
        source = np.maximum.accumulate(written, axis=1)
        first = np.take_along_axis(first, np.maximum(source, 0), axis=1)
        unwritten = source < 0
    first[unwritten] = 0.0
    end = first[np.arange(len(counts)), counts - 1][:, None, :]
    return first, np.where(unwritten, end, first)


def _slot_timing(duration: np.ndarray, counts: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(slot starts flattened in world order, each world's period) [s]; ``rows``: the (world, slot) mask of real
    slots."""
    d = np.zeros(rows.shape)
    d[rows] = duration
    elapsed = np.cumsum(d, axis=1)  # sequential, as the programs' slot_starts / period sum them
    starts = np.concatenate([np.zeros((len(counts), 1)), elapsed[:, :-1]], axis=1)[rows]
    return starts, elapsed[np.arange(len(counts)), counts - 1]
