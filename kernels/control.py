"""Controllers executed on the device: one struct holds every world's compiled controller.

:func:`compile_control` turns host programs (the genomes of :mod:`crawlies.optim.genomes`, read through the
protocols of :mod:`crawlies.kernels.programs`) or command tables into flat arrays; :func:`eval_controller`
writes ``State.channel_command`` for one world.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np
import warp as wp

from crawlies.kernels.model import CompiledModel, Model
from crawlies.kernels.opcode_compile import opcode_batch_arrays, opcode_loop_arrays
from crawlies.kernels.physics import TWO_PI, SimParams, State
from crawlies.kernels.programs import (
    DEVICE_TREE_LIMITS,
    ExpressionProgram,
    OpcodeSequence,
    PeriodicProgram,
    TreeLimits,
)
from crawlies.kernels.step import angular_sensor, body_tilt, claw_sensor, foot_load, spring_sensor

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
    # cpg contact feedback (Tegotae): per global channel, its leg's foot (global node, -1: none), the gain
    # [rad/s per body weight] and the leg's reference phase [rad]; cpg_feedback_on = 0 skips it entirely
    cpg_foot: wp.array(dtype=wp.int32)
    cpg_feedback: wp.array(dtype=wp.float32)
    cpg_leg_phase: wp.array(dtype=wp.float32)
    cpg_feedback_limit: wp.array(dtype=wp.float32)  # most σ N as a share of 2π f (0: no limit), per channel
    cpg_feedback_on: int
    # cpg phase warp: per global channel k and ω; the phase θ runs θ − k sin(θ − ω) (cpg_warp_on = 0: none)
    cpg_warp: wp.array(dtype=wp.float32)
    cpg_warp_phase: wp.array(dtype=wp.float32)  # [rad]
    cpg_warp_on: int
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
    tilt = body_tilt(s.node_q[m.world_head_node[w]], s.node_q[m.world_tail_node[w]], m.world_rest_tilt[w])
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
        ratio, contact = spring_sensor(p, s.node_q[a], s.node_q[b], m.spring_rest_length[e], m.node_radius[a],
                                       m.node_radius[b])
    elif kind == 1:
        a = m.angular_a[e]
        c = m.angular_c[e]
        ratio = angular_sensor(s.node_q[a], s.node_q[c], m.node_rest[a], m.node_rest[c])
    else:
        node = m.claw_node[e]
        ratio, contact = claw_sensor(p, s.node_q[node], m.node_radius[node], s.claw_grip[e])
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
    arg = TWO_PI * c.cpg_frequency[g] * t + c.cpg_phase[g]
    if c.cpg_warp_on != 0:
        arg = cpg_warped(c, g, arg)
    return c.cpg_offset[g] + c.cpg_amplitude[g] * wp.sin(arg)


@wp.func
def cpg_warped(c: Control, g: int, arg: float):
    """Channel g's phase θ warped to θ − k sin(θ − ω): with 0 < k < 1 it runs (1 − k) times as fast where
    θ − ω is near 0 and (1 + k) times as fast half a cycle later (a slow stance, a quick swing)."""
    return arg - c.cpg_warp[g] * wp.sin(arg - c.cpg_warp_phase[g])


@wp.func
def opcode_command(c: Control, w: int, j: int, nch: int, slot: int, later_loop: bool):
    row = c.op_table_start[w] + slot * nch + j
    if later_loop:
        return c.op_steady[row]
    return c.op_first[row]


@wp.func
def cpg_lag_next(c: Control, g: int, t: float, lag: float, load: float, p: SimParams):
    """Channel g's phase lag after one control step of contact feedback (Tegotae, Owaki et al. 2013):
    d lag / dt = σ · N · cos ψ with ψ = 2π f t + leg phase − lag, N the foot's load [body weights]. A leg
    still loaded where ψ passes 0 (its lift-off) is held in stance until it unloads; one that lands early
    (ψ near π) is advanced into stance."""
    psi = TWO_PI * c.cpg_frequency[g] * t + c.cpg_leg_phase[g] - lag
    step_gain = float(p.control_every) * p.dt * c.cpg_feedback[g] * load
    limit = c.cpg_feedback_limit[g]
    if limit > 0.0:  # σ N < 2π f: the phase always advances, so a leg is slowed in stance but never stopped
        most = limit * TWO_PI * c.cpg_frequency[g]
        step_gain = float(p.control_every) * p.dt * wp.min(c.cpg_feedback[g] * load, most)
    return lag + step_gain * wp.cos(psi)


@wp.func
def cpg_lagged_command(c: Control, g: int, t: float, lag: float):
    """:func:`cpg_command` with the phase held back by ``lag`` [rad]."""
    arg = TWO_PI * c.cpg_frequency[g] * t + c.cpg_phase[g] - lag
    if c.cpg_warp_on != 0:
        arg = cpg_warped(c, g, arg)
    return c.cpg_offset[g] + c.cpg_amplitude[g] * wp.sin(arg)


@wp.func
def cpg_feedback_command(m: Model, c: Control, s: State, p: SimParams, w: int, g: int, t: float):
    """Channel g's CPG command at time t after advancing its contact-feedback lag (in ``s.channel_lag``) by one
    control step from the foot positions in ``s.node_q``."""
    lag = s.channel_lag[g]
    foot = c.cpg_foot[g]
    if foot >= 0:
        load = foot_load(p, s.node_q[foot], m.node_radius[foot], m.node_mass[foot], m.world_mass[w])
        lag = cpg_lag_next(c, g, t, lag, load, p)
        s.channel_lag[g] = lag
    return wp.clamp(cpg_lagged_command(c, g, t, lag), -1.0, 1.0)


@wp.func
def eval_controller(m: Model, c: Control, s: State, p: SimParams, w: int, t: float):
    """Write world w's channel commands for time t [s]."""
    if c.kind == 2 and c.cpg_feedback_on != 0:
        for g in range(m.world_channel_start[w], m.world_channel_start[w + 1]):
            s.channel_command[g] = cpg_feedback_command(m, c, s, p, w, g, t)
        return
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
    c.cpg_foot = zi
    c.cpg_feedback = c.cpg_leg_phase = c.cpg_feedback_limit = zf
    c.cpg_feedback_on = 0
    c.cpg_warp = c.cpg_warp_phase = zf
    c.cpg_warp_on = 0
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


def compile_cpg(cm: CompiledModel, programs: Sequence[PeriodicProgram]) -> Control:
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
    if any(len(getattr(prog, "feedback", ())) for prog in programs):
        foot, gain, leg_phase, limit = _cpg_feedback_arrays(cm, programs)
        c.cpg_foot = _i32(foot, cm.device)
        c.cpg_feedback, c.cpg_leg_phase, c.cpg_feedback_limit = (_f32(x, cm.device) for x in (gain, leg_phase, limit))
        c.cpg_feedback_on = 1
    if any(len(getattr(prog, "warp", ())) for prog in programs):
        c.cpg_warp, c.cpg_warp_phase = (_f32(x, cm.device) for x in _cpg_warp_arrays(cm, programs))
        c.cpg_warp_on = 1
    return c


def _cpg_warp_arrays(cm: CompiledModel, programs: Sequence[PeriodicProgram]):
    """Per global channel: phase-warp strength k and centre ω [rad]; a program without a warp contributes 0 / 0."""
    warp, centre = [], []
    for w, (prog, spec) in enumerate(zip(programs, cm.specs, strict=True)):
        n = spec.channel_count
        k = np.asarray(getattr(prog, "warp", ()) or [0.0] * n, dtype=np.float64)
        om = np.asarray(getattr(prog, "warp_phase", ()) or [0.0] * n, dtype=np.float64)
        if not (k.shape == om.shape == (n,)):
            raise ValueError(f"cpg: world {w}: warp and warp_phase: expected {n} channels each, got "
                             f"{k.shape[0]} and {om.shape[0]}")
        if not (np.all(np.abs(k) < 1.0) and np.all(np.isfinite(om))):
            raise ValueError(f"cpg: world {w}: warp: expected strengths in (-1, 1) and finite phases")
        warp.append(k)
        centre.append(om)
    return np.concatenate(warp), np.concatenate(centre)


def _cpg_feedback_arrays(cm: CompiledModel, programs: Sequence[PeriodicProgram]):
    """Per global channel: foot node (global index, -1 for none), feedback gain, leg phase and feedback limit; a
    program without feedback contributes -1 / 0 / 0 / 0."""
    foot, gain, leg_phase, limits = [], [], [], []
    for w, (prog, spec) in enumerate(zip(programs, cm.specs, strict=True)):
        n = spec.channel_count
        f = np.asarray(getattr(prog, "foot", ()) or [-1] * n, dtype=np.int64)
        k = np.asarray(getattr(prog, "feedback", ()) or [0.0] * n, dtype=np.float64)
        lp = np.asarray(getattr(prog, "leg_phase", ()) or [0.0] * n, dtype=np.float64)
        if not (f.shape == k.shape == lp.shape == (n,)):
            raise ValueError(f"cpg: world {w}: feedback, foot and leg_phase: expected {n} channels each, got "
                             f"{k.shape[0]}, {f.shape[0]} and {lp.shape[0]}")
        if np.any((f < -1) | (f >= spec.node_count)) or not np.all(np.isfinite(k)) or not np.all(np.isfinite(lp)):
            raise ValueError(f"cpg: world {w}: feet must be node indices (or -1) and gains and phases finite")
        limit = float(getattr(prog, "feedback_limit", 0.0))
        if not 0.0 <= limit < 1.0:
            raise ValueError(f"cpg: world {w}: feedback_limit: expected a share in [0, 1), got {limit!r}")
        foot.append(np.where(f >= 0, f + cm.starts["node"][w], -1))
        gain.append(k)
        leg_phase.append(lp)
        limits.append(np.full(n, limit))
    return tuple(np.concatenate(x) for x in (foot, gain, leg_phase, limits))


def compile_opcodes(cm: CompiledModel, programs: Sequence[OpcodeSequence]) -> Control:
    c = _empty_control(cm.device)
    c.kind = CONTROL_OPCODES
    actuators = np.array([spec.actuator_count for spec in cm.specs], dtype=np.int64)
    claws = np.array([len(spec.claws) for spec in cm.specs], dtype=np.int64)
    arrays = opcode_batch_arrays(programs, actuators, claws)
    if arrays is None:  # one program much longer than the rest: the dense tables would not pay off
        arrays = opcode_loop_arrays(programs, cm.specs)
    counts, period, starts, first, steady = arrays
    c.op_world_start = _i32(np.concatenate([[0], np.cumsum(counts)]), cm.device)
    c.op_period = _f32(period, cm.device)
    c.op_slot_start = _f32(starts, cm.device)
    c.op_table_start = _i32(np.concatenate([[0], np.cumsum(counts * (actuators + claws))[:-1]]), cm.device)
    c.op_first = _f32(first, cm.device)
    c.op_steady = _f32(steady, cm.device)
    return c


def compile_trees(
    cm: CompiledModel, programs: Sequence[ExpressionProgram], limits: TreeLimits = DEVICE_TREE_LIMITS
) -> Control:
    """Postfix bytecode of every channel's tree; each program is first checked against ``limits`` by its own
    ``validate`` (the interpreter's stack holds ``limits.stack_size`` values per channel)."""
    c = _empty_control(cm.device)
    c.kind = CONTROL_TREES
    ops: list[int] = []
    vals: list[float] = []
    lengths: list[int] = []
    for w, (prog, spec) in enumerate(zip(programs, cm.specs, strict=True)):
        try:
            prog.validate(spec.channel_count, limits)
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
    c.tree_stack_size = int(limits.stack_size)
    c.tree_stack = wp.zeros(max(cm.channel_count, 1) * limits.stack_size, dtype=wp.float32, device=cm.device)
    return c


def compile_control(
    cm: CompiledModel, controls, seconds: float, *, tree_limits: TreeLimits = DEVICE_TREE_LIMITS
) -> Control:
    """Dispatch on what the user passed: None, command tables, or a list of programs (one per world).

    Programs (:mod:`crawlies.kernels.programs`' protocols) are dispatched on their ``kind``: ``"opcodes"``,
    ``"trees"`` or ``"cpg"``; trees are compiled against ``tree_limits``.
    """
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
    if isinstance(first, np.ndarray) or isinstance(first, (list, tuple)):
        return compile_table(cm, [np.asarray(x) for x in items], seconds)
    kind = getattr(first, "kind", None)
    if kind == "opcodes":
        return compile_opcodes(cm, items)
    if kind == "trees":
        return compile_trees(cm, items, tree_limits)
    if kind == "cpg":
        return compile_cpg(cm, items)
    raise TypeError(f"controls: expected None, command arrays or controller programs, got {type(first).__name__}")
