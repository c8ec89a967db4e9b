"""Controllers executed on the device: one struct holds every world's compiled controller.

:func:`compile_control` turns host programs (see :mod:`crawlies.kernels.controllers`) or command
tables into flat arrays; :func:`eval_controller` writes ``State.channel_command`` for one world.
"""

from __future__ import annotations

import functools
import itertools
import operator
from collections.abc import Sequence
from typing import Any, cast

import numpy as np
import warp as wp

from crawlies.kernels.controllers import (
    OP_CLOSE,
    OP_CONTRACT,
    OP_EXTEND,
    OP_KIND_COUNT,
    OP_NOTHING,
    OP_OPEN,
    OP_WAVE_CONTRACT,
    OP_WAVE_EXTEND,
    CpgProgram,
    OpcodeProgram,
    TreeConfig,
    TreeProgram,
)
from crawlies.kernels.model import CompiledModel, Model
from crawlies.kernels.physics import TWO_PI, SimParams, State, penetration

CONTROL_NONE, CONTROL_TABLE, CONTROL_CPG, CONTROL_OPCODES, CONTROL_TREES = range(5)


@wp.struct
class Control:
    kind: int
    # table: world w's commands for frame f, channel c at table_value[table_world_start[w] + f * C_w + c]
    table_value: wp.array(dtype=wp.float32)
    table_world_start: wp.array(dtype=wp.int32)
    table_frame_count: int
    table_frame_dt: float  # [s]
    # cpg: per global channel
    cpg_frequency: wp.array(dtype=wp.float32)  # [Hz]
    cpg_amplitude: wp.array(dtype=wp.float32)
    cpg_phase: wp.array(dtype=wp.float32)  # [rad]
    cpg_offset: wp.array(dtype=wp.float32)
    # opcodes: slots of world w are op_world_start[w]:op_world_start[w+1]; command tables are
    # (slot, channel) row-major starting at op_table_start[w]
    op_world_start: wp.array(dtype=wp.int32)
    op_period: wp.array(dtype=wp.float32)  # loop period [s] per world
    op_slot_start: wp.array(dtype=wp.float32)  # slot start within the loop [s]
    op_table_start: wp.array(dtype=wp.int32)
    op_first: wp.array(dtype=wp.float32)  # commands during the first loop
    op_steady: wp.array(dtype=wp.float32)  # commands in every later loop
    # trees: channel c's bytecode is tree_op/tree_value[tree_code_start[c]:tree_code_start[c+1]]
    tree_code_start: wp.array(dtype=wp.int32)
    tree_op: wp.array(dtype=wp.int32)
    tree_value: wp.array(dtype=wp.float32)
    tree_stack: wp.array(dtype=wp.float32)  # scratch, tree_stack_size per channel
    tree_stack_size: int


# -- device evaluation ---------------------------------------------------------------------------------
@wp.func
def loop_phase(period: float, t: float):
    """(loop index, time within the loop [s]) at time t of a program looping every ``period`` [s]."""
    loop = wp.floor(t / period)
    return loop, t - loop * period


@wp.func
def opcode_phase(c: Control, w: int, t: float):
    """(loop index, time within the loop [s]) of world w's op-code program at time t."""
    return loop_phase(c.op_period[w], t)


@wp.func
def slot_at(slot_start: wp.array(dtype=wp.float32), k0: int, n: int, phase: float):
    """Slot (0 .. n-1) active at loop ``phase`` [s] of the program whose n slot starts begin at k0."""
    k = int(0)
    for j in range(1, n):
        if slot_start[k0 + j] <= phase:
            k = j
    return k


@wp.func
def opcode_slot(c: Control, w: int, t: float):
    """Row of world w's op-code command tables active at time t (first-loop rows, or later-loop rows)."""
    k0 = c.op_world_start[w]
    loop, phase = opcode_phase(c, w, t)
    return slot_at(c.op_slot_start, k0, c.op_world_start[w + 1] - k0, phase), loop >= 1.0


@wp.func
def opcode_advance(c: Control, w: int, op0: int, op_count: int, t: float, slot: int, last_loop: float):
    """(slot, loop index) of world w's op-code program at time t, found by advancing from ``slot``, the slot
    of the previous control step (in loop ``last_loop``), instead of scanning the whole program as
    :func:`opcode_slot` does: time only grows and slot starts are sorted, so it is the same slot. A new
    loop starts again from slot 0. ``op0``, ``op_count``: the program's first slot and slot count."""
    loop, phase = opcode_phase(c, w, t)
    k = slot
    if loop != last_loop:
        k = int(0)
    while k + 1 < op_count:
        if c.op_slot_start[op0 + k + 1] <= phase:
            k += 1
        else:
            break
    return k, loop


@wp.func
def body_sensors(m: Model, s: State, w: int):
    """Centre-of-mass height above its rest height [m] and body tilt relative to rest [rad]."""
    com_y = float(0.0)
    for i in range(m.world_node_start[w], m.world_node_start[w + 1]):
        com_y += m.node_mass[i] * s.node_q[i][1]
    height = com_y / m.world_mass[w] - m.world_rest_com[w][1]
    d = s.node_q[m.world_head_node[w]] - s.node_q[m.world_tail_node[w]]
    tilt = wp.atan2(d[1], wp.sqrt(d[0] * d[0] + d[2] * d[2])) - m.world_rest_tilt[w]
    return height, tilt


@wp.func
def channel_sensors(m: Model, s: State, p: SimParams, gch: int):
    """(length ratio, contact) sensors of global channel gch."""
    kind = m.channel_kind[gch]
    e = m.channel_element[gch]
    ratio = float(1.0)
    contact = float(0.0)
    if kind == 0:
        a = m.spring_a[e]
        b = m.spring_b[e]
        ratio = wp.length(s.node_q[b] - s.node_q[a]) / m.spring_rest_length[e]
        from_a = penetration(p, s.node_q[a], m.node_radius[a])
        from_b = penetration(p, s.node_q[b], m.node_radius[b])
        if wp.max(from_a, from_b) > 0.0:
            contact = 1.0
    elif kind == 1:
        a = m.angular_a[e]
        b = m.angular_b[e]
        c = m.angular_c[e]
        ratio = wp.length(s.node_q[a] - s.node_q[c]) / wp.length(m.node_rest[a] - m.node_rest[c])
    else:
        node = m.claw_node[e]
        if penetration(p, s.node_q[node], m.node_radius[node]) > -p.claw_contact_margin:
            contact = 1.0
        if s.claw_grip[e] != 0:
            ratio = 0.0
    return ratio, contact


@wp.func
def tree_value(c: Control, gch: int, t: float, ratio: float, contact: float, height: float, tilt: float):
    """Interpret channel gch's postfix bytecode with the given terminal values."""
    base = gch * c.tree_stack_size
    sp = int(0)
    for pc in range(c.tree_code_start[gch], c.tree_code_start[gch + 1]):
        op = c.tree_op[pc]
        if op < 10:
            v = c.tree_value[pc]
            if op == 1:
                v = t
            elif op == 2:
                v = ratio
            elif op == 3:
                v = contact
            elif op == 4:
                v = height
            elif op == 5:
                v = tilt
            c.tree_stack[base + sp] = v
            sp += 1
        elif op < 20:
            y = c.tree_stack[base + sp - 1]
            x = c.tree_stack[base + sp - 2]
            r = float(0.0)
            if op == 10:
                r = x + y
            elif op == 11:
                r = x - y
            elif op == 12:
                r = x * y
            elif op == 13:
                r = 1.0
                if wp.abs(y) > 1.0e-3:
                    r = x / y
            elif op == 14:
                r = wp.min(x, y)
            else:
                r = wp.max(x, y)
            sp -= 1
            c.tree_stack[base + sp - 1] = r
        elif op < 30:
            x = c.tree_stack[base + sp - 1]
            r = -x
            if op == 20:
                r = wp.sin(x)
            elif op == 21:
                r = wp.cos(x)
            elif op == 23:
                r = wp.abs(x)
            c.tree_stack[base + sp - 1] = r
        else:
            z = c.tree_stack[base + sp - 1]
            y = c.tree_stack[base + sp - 2]
            x = c.tree_stack[base + sp - 3]
            r = z
            if x > 0.0:
                r = y
            sp -= 2
            c.tree_stack[base + sp - 1] = r
    out = c.tree_stack[base]
    if not wp.isfinite(out):
        out = 0.0
    return out


@wp.func
def channel_command(
    m: Model,
    c: Control,
    w: int,
    g: int,
    t: float,
    slot: int,
    later_loop: bool,
    ratio: float,
    contact: float,
    height: float,
    tilt: float,
):
    """Command of global channel g of world w at time t; sensors are only read by expression trees."""
    chan0 = m.world_channel_start[w]
    nch = m.world_channel_start[w + 1] - chan0
    u = float(0.0)
    if c.kind == 1:
        u = table_command(c, w, g - chan0, nch, t)
    elif c.kind == 2:
        u = cpg_command(c, g, t)
    elif c.kind == 3:
        u = opcode_command(c, w, g - chan0, nch, slot, later_loop)
    elif c.kind == 4:
        u = tree_value(c, g, t, ratio, contact, height, tilt)
    return wp.clamp(u, -1.0, 1.0)


# The open-loop controllers' laws, one per kind (before clamping); local channel j of nch.
@wp.func
def table_command(c: Control, w: int, j: int, nch: int, t: float):
    frame = wp.min(int(t / c.table_frame_dt), c.table_frame_count - 1)
    return c.table_value[c.table_world_start[w] + frame * nch + j]


@wp.func
def cpg_command(c: Control, g: int, t: float):
    return c.cpg_offset[g] + c.cpg_amplitude[g] * wp.sin(TWO_PI * c.cpg_frequency[g] * t + c.cpg_phase[g])


@wp.func
def opcode_command(c: Control, w: int, j: int, nch: int, slot: int, later_loop: bool):
    row = c.op_table_start[w] + slot * nch + j
    if later_loop:
        return c.op_steady[row]
    return c.op_first[row]


@wp.func
def eval_controller(m: Model, c: Control, s: State, p: SimParams, w: int, t: float):
    """Write world w's channel commands for time t [s]."""
    slot = int(0)
    later = False
    height = float(0.0)
    tilt = float(0.0)
    if c.kind == 3:
        slot, later = opcode_slot(c, w, t)
    if c.kind == 4:
        height, tilt = body_sensors(m, s, w)
    for g in range(m.world_channel_start[w], m.world_channel_start[w + 1]):
        ratio = float(1.0)
        contact = float(0.0)
        if c.kind == 4:
            ratio, contact = channel_sensors(m, s, p, g)
        s.channel_command[g] = channel_command(m, c, w, g, t, slot, later, ratio, contact, height, tilt)


# -- host compilation ----------------------------------------------------------------------------------
def _empty_control(device: str) -> Control:
    c = Control()
    c.kind = CONTROL_NONE
    zf = wp.zeros(1, dtype=wp.float32, device=device)
    zi = wp.zeros(2, dtype=wp.int32, device=device)
    c.table_value = zf
    c.table_world_start = zi
    c.table_frame_count = 1
    c.table_frame_dt = 1.0
    c.cpg_frequency = c.cpg_amplitude = c.cpg_phase = c.cpg_offset = zf
    c.op_world_start = zi
    c.op_period = zf
    c.op_slot_start = zf
    c.op_table_start = zi
    c.op_first = c.op_steady = zf
    c.tree_code_start = zi
    c.tree_op = zi
    c.tree_value = zf
    c.tree_stack = zf
    c.tree_stack_size = 1
    return c


def control_layout(c: Control) -> tuple:
    """What a launch bound to ``c`` depends on besides array contents: every array's shape and dtype and
    every scalar's value. Two controls of one layout can share launches (and captured graphs) by copying
    one's arrays into the other's (:func:`copy_control`)."""
    out = []
    # mypy types a @wp.struct class as the plain class (it ignores a class decorator's return type); at run
    # time Control is a Warp Struct, whose ``vars`` are its fields in declaration order.
    for name in cast(Any, Control).vars:
        v = getattr(c, name)
        out.append((name, v.shape, v.dtype.__name__) if isinstance(v, wp.array) else (name, v))
    return tuple(out)


def copy_control(dst: Control, src: Control) -> None:
    """Copy ``src``'s array contents into ``dst``'s arrays (same :func:`control_layout`), on the device."""
    if control_layout(dst) != control_layout(src):
        raise ValueError("copy_control: the two controls differ in layout")
    for name in cast(Any, Control).vars:
        a, b = getattr(dst, name), getattr(src, name)
        if isinstance(a, wp.array) and a is not b:
            wp.copy(a, b)


def _f32(x, device):
    return wp.array(np.ascontiguousarray(x, dtype=np.float32).ravel(), dtype=wp.float32, device=device)


def _i32(x, device):
    return wp.array(np.ascontiguousarray(x, dtype=np.int32).ravel(), dtype=wp.int32, device=device)


def compile_table(cm: CompiledModel, tables: Sequence[np.ndarray], seconds: float) -> Control:
    """Command tables, one (frames, channel_count) array per world, each row held for seconds / frames."""
    c = _empty_control(cm.device)
    if len(tables) != cm.world_count:
        raise ValueError(f"controls: expected one command table per world ({cm.world_count}), got {len(tables)}")
    frames = {np.shape(t)[0] for t in tables}
    if len(frames) != 1:
        raise ValueError(f"controls: expected the same number of frames in every world's table, got {sorted(frames)}")
    f = frames.pop()
    rows = []
    for w, (t, spec) in enumerate(zip(tables, cm.specs, strict=True)):
        t = np.asarray(t, dtype=np.float64)
        if t.ndim != 2 or f < 1:
            raise ValueError(f"controls: world {w}: expected shape (frames >= 1, channels), got {t.shape}")
        if t.shape[1] == len(spec.muscles) and t.shape[1] < spec.channel_count:
            t = np.concatenate([t, np.zeros((f, spec.channel_count - t.shape[1]))], axis=1)
        if t.shape[1] != spec.channel_count:
            raise ValueError(
                f"controls: world {w} ({spec.name}): expected {spec.channel_count} channels "
                f"(muscles, actuated angular springs, claws) or {len(spec.muscles)} muscles, got {t.shape[1]}"
            )
        if not np.all(np.isfinite(t)):
            raise ValueError(f"controls: world {w}: commands must be finite")
        rows.append(np.clip(t, -1.0, 1.0).ravel())
    c.kind = CONTROL_TABLE
    c.table_value = _f32(np.concatenate(rows), cm.device)
    c.table_world_start = _i32(np.concatenate([[0], np.cumsum([len(r) for r in rows])[:-1]]), cm.device)
    c.table_frame_count = int(f)
    c.table_frame_dt = float(seconds) / f if seconds > 0 else 1.0
    return c


def compile_cpg(cm: CompiledModel, programs: Sequence[CpgProgram]) -> Control:
    c = _empty_control(cm.device)
    c.kind = CONTROL_CPG
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("frequency", "amplitude", "phase", "offset")}
    for w, (prog, spec) in enumerate(zip(programs, cm.specs, strict=True)):
        if len(prog.amplitude) != spec.channel_count:
            raise ValueError(f"cpg: world {w}: expected {spec.channel_count} channels, got {len(prog.amplitude)}")
        for k in cols:
            cols[k].append(np.asarray(getattr(prog, k), dtype=np.float64))
    c.cpg_frequency, c.cpg_amplitude, c.cpg_phase, c.cpg_offset = (
        _f32(np.concatenate(cols[k]), cm.device) for k in ("frequency", "amplitude", "phase", "offset")
    )
    return c


def opcode_tables(prog: OpcodeProgram, actuator_count: int, claw_count: int) -> tuple[np.ndarray, np.ndarray]:
    """(first-loop, later-loop) command tables of shape (slot_count, channel_count).

    Row k holds the commands after slot k's writes (``OpcodeProgram.slot_writes``: single ops write at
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


def compile_opcodes(cm: CompiledModel, programs: Sequence[OpcodeProgram]) -> Control:
    c = _empty_control(cm.device)
    c.kind = CONTROL_OPCODES
    actuators = np.array([spec.actuator_count for spec in cm.specs], dtype=np.int64)
    claws = np.array([len(spec.claws) for spec in cm.specs], dtype=np.int64)
    arrays = _opcode_batch(programs, actuators, claws)
    if arrays is None:  # one program much longer than the rest: the dense tables would not pay off
        arrays = _opcode_loop(programs, cm.specs)
    counts, period, starts, first, steady = arrays
    c.op_world_start = _i32(np.concatenate([[0], np.cumsum(counts)]), cm.device)
    c.op_period = _f32(period, cm.device)
    c.op_slot_start = _f32(starts, cm.device)
    c.op_table_start = _i32(np.concatenate([[0], np.cumsum(counts * (actuators + claws))[:-1]]), cm.device)
    c.op_first = _f32(first, cm.device)
    c.op_steady = _f32(steady, cm.device)
    return c


def _opcode_loop(programs: Sequence[OpcodeProgram], specs) -> tuple[np.ndarray, ...]:
    """(slot counts, periods, slot starts, first-loop tables, later-loop tables) of a batch, flattened in
    world order, one program at a time: the reference :func:`_opcode_batch` is tested against."""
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


def _validate_world(w: int, prog: OpcodeProgram, actuator_count: int, claw_count: int) -> None:
    try:
        prog.validate(actuator_count, claw_count, _loose_opcode_config())
    except ValueError as exc:
        raise ValueError(f"world {w}: {exc}") from exc


#: Getters of the Op fields _opcode_batch reads.
_OP_FIELDS = tuple(
    map(operator.attrgetter, ("kind", "target", "magnitude", "duration", "stride", "count", "shift", "hold"))
)
#: Largest dense (world, slot, channel) table :func:`_opcode_batch` builds before leaving it to the loop.
_DENSE_LIMIT = 2**25
#: Most slots :func:`_opcode_batch` forward-fills one at a time (beyond, a fixed number of NumPy calls).
_FILL_LOOP_SLOTS = 64


def _opcode_batch(programs: Sequence[OpcodeProgram], actuators: np.ndarray, claws: np.ndarray):
    """:func:`_opcode_loop` for a whole batch in NumPy (a GA generation of 4,096 programs spent ~0.15 s in
    the per-program loop): the same validation (a bad program is reported by ``OpcodeProgram.validate``'s
    own message) and bit-identical arrays. ``None`` when the dense (world, slot, channel) tables would
    exceed :data:`_DENSE_LIMIT` entries."""
    w_count = len(programs)
    counts = np.fromiter((len(p.ops) for p in programs), dtype=np.int64, count=w_count)
    channels = actuators + claws
    slots, width = int(counts.max(initial=0)), int(channels.max(initial=0))
    config = _loose_opcode_config()
    if (w_count == 0 or counts.min() < config.min_ops or slots > config.max_ops
            or w_count * slots * max(width, 1) > _DENSE_LIMIT):
        return None  # the loop reports bad lengths
    flat = list(itertools.chain.from_iterable(p.ops for p in programs))
    # One array per field (faster than one tuple per op through a single np.fromiter).
    kind, target, magnitude, duration, *group = (
        np.fromiter(map(get, flat), dtype=np.float64, count=len(flat)) for get in _OP_FIELDS)
    stride, count, shift, hold = (x.astype(np.int64) for x in group)
    world = np.repeat(np.arange(w_count), counts)
    slot = np.arange(len(flat)) - np.repeat(np.cumsum(counts) - counts, counts)
    n, a, k = counts[world], actuators[world], claws[world]

    # Validation: any doubt goes to the program's own validate(), which names the first bad op.
    wave = (kind == OP_WAVE_CONTRACT) | (kind == OP_WAVE_EXTEND)
    actuated = (kind == OP_CONTRACT) | (kind == OP_EXTEND) | wave
    limit = np.where(kind == OP_NOTHING, 1, np.where(actuated, a, k))
    ok = (np.isin(kind, np.arange(OP_KIND_COUNT)) & (target >= 0) & (target < np.maximum(limit, 1))
          & ((kind == OP_NOTHING) | (limit > 0)) & (magnitude >= 0.0) & (magnitude <= 1.0)
          & np.isfinite(duration) & (duration > 0.0))
    ok &= np.where(wave, (stride >= 1) & (count >= 1) & (count <= a) & (np.abs(shift) <= config.max_shift)
                   & (hold >= 0) & (hold <= config.max_hold),
                   (stride == 1) & (count == 1) & (shift == 0) & (hold == 0))
    if not ok.all():
        for w in np.unique(world[~ok]):
            _validate_world(int(w), programs[w], int(actuators[w]), int(claws[w]))
        raise AssertionError("opcodes: the batch validation and OpcodeProgram.validate disagree")

    # Writes, in the order OpcodeProgram.slot_writes applies them: by op, then member (and its antagonist).
    members = np.where(wave, count * np.where(hold > 0, 2, 1), np.where(kind == OP_NOTHING, 0, 1))
    e = np.repeat(np.arange(len(flat)), members)
    j = np.arange(len(e)) - np.repeat(np.cumsum(members) - members, members)
    ke, me, ne, we = kind[e], magnitude[e], n[e], wave[e]
    held = we & (hold[e] > 0)
    member, antagonist = np.where(held, j // 2, j), held & (j % 2 == 1)
    claw_op = (ke == OP_CLOSE) | (ke == OP_OPEN)
    # contract: -magnitude, extend: +magnitude (waves alike), close: +1, open: -1; antagonists the opposite.
    u = np.where((ke == OP_CONTRACT) | (ke == OP_WAVE_CONTRACT), -me, me)
    u = np.where(claw_op, np.where(ke == OP_CLOSE, 1.0, -1.0), u)
    u = np.where(antagonist, -u, u)
    at = (slot[e] + member * shift[e]) % ne
    at = np.where(antagonist, (at + hold[e]) % ne, at)
    t = target[e].astype(np.int64)
    channel = np.where(we, (t + member * stride[e]) % np.maximum(a[e], 1), np.where(claw_op, a[e] + t, t))
    # The last write of each (world, slot, channel) wins: stable sort by that key keeps write order.
    key = (world[e] * slots + at) * width + channel
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    last = np.ones(len(order), dtype=bool)
    last[:-1] = sorted_key[1:] != sorted_key[:-1]
    first = np.full((w_count, slots, width), np.nan)  # NaN: not written in this slot (a write is never NaN)
    first.reshape(-1)[sorted_key[last]] = u[order][last]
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
    end = first[np.arange(w_count), counts - 1][:, None, :]
    steady = np.where(unwritten, end, first)

    rows = np.arange(slots)[None, :] < counts[:, None]
    keep = rows[:, :, None] & (np.arange(width)[None, None, :] < channels[:, None, None])
    d = np.zeros((w_count, slots))
    d[rows] = duration
    elapsed = np.cumsum(d, axis=1)  # sequential, as OpcodeProgram.slot_starts / period sum them
    starts = np.concatenate([np.zeros((w_count, 1)), elapsed[:, :-1]], axis=1)[rows]
    period = elapsed[np.arange(w_count), counts - 1]
    return counts, period, starts, first[keep], steady[keep]


@functools.cache
def _loose_opcode_config():
    from crawlies.kernels.controllers import OpcodeConfig

    # The device accepts any well-formed program; length bounds are the optimizer's business.
    return OpcodeConfig(min_ops=1, max_ops=10_000, min_duration=1e-9, max_duration=1e9)


def compile_trees(cm: CompiledModel, programs: Sequence[TreeProgram], config: TreeConfig | None = None) -> Control:
    config = config or TreeConfig()
    c = _empty_control(cm.device)
    c.kind = CONTROL_TREES
    ops: list[int] = []
    vals: list[float] = []
    lengths: list[int] = []
    for w, (prog, spec) in enumerate(zip(programs, cm.specs, strict=True)):
        try:
            prog.validate(spec.channel_count, config)
        except ValueError as exc:
            raise ValueError(f"world {w}: {exc}") from exc
        for tree in prog.trees:
            tree_ops, tree_vals = tree.postfix_code()
            ops.extend(tree_ops)
            vals.extend(tree_vals)
            lengths.append(len(tree_ops))
    c.tree_code_start = _i32(np.concatenate([[0], np.cumsum(lengths)]), cm.device)
    c.tree_op = _i32(ops, cm.device)
    c.tree_value = _f32(vals, cm.device)
    c.tree_stack_size = int(config.stack_size)
    c.tree_stack = wp.zeros(max(cm.channel_count, 1) * config.stack_size, dtype=wp.float32, device=cm.device)
    return c


def compile_control(cm: CompiledModel, controls, seconds: float, *, tree_config: TreeConfig | None = None) -> Control:
    """Dispatch on what the user passed: None, command tables, or a list of programs (one per world)."""
    if controls is None:
        return _empty_control(cm.device)
    if isinstance(controls, np.ndarray) and controls.ndim == 3:
        items = list(controls)
    else:
        items = list(controls) if isinstance(controls, (list, tuple)) else [controls]
    if len(items) == 1 and cm.world_count > 1:
        items = items * cm.world_count
    if len(items) != cm.world_count:
        raise ValueError(f"controls: expected one entry per world ({cm.world_count}), got {len(items)}")
    first = items[0]
    if not all(type(x) is type(first) for x in items):
        raise TypeError("controls: every world must use the same kind of controller")
    if isinstance(first, OpcodeProgram):
        return compile_opcodes(cm, items)
    if isinstance(first, TreeProgram):
        return compile_trees(cm, items, tree_config)
    if isinstance(first, CpgProgram):
        return compile_cpg(cm, items)
    if isinstance(first, np.ndarray) or isinstance(first, (list, tuple)):
        return compile_table(cm, [np.asarray(x) for x in items], seconds)
    raise TypeError(f"controls: expected None, command arrays or controller programs, got {type(first).__name__}")
