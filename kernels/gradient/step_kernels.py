"""Per-step kernels of the differentiable rollout (host side: :mod:`crawlies.kernels.gradient.simulator`).

Each kernel is launched over elements (channels, springs, angular springs, claws, nodes) for one step
and reads row ``row`` of per-step history buffers, writing row ``row + 1`` (or accumulating into row
``row`` of a force buffer zeroed before the step), so nothing a later step needs is overwritten and
``wp.Tape`` can replay the adjoints. The force laws are the pure ``@wp.func``'s of
:mod:`crawlies.kernels.physics`, the step's shared pieces those of :mod:`crawlies.kernels.step` (muscle lag,
control clock, work, failure bound) and the controller functions of :mod:`crawlies.kernels.control`: the
forward backends run the same arithmetic. What is only here are the two *smoothing* variants used for
gradients (both exactly the forward law when their width is 0):

- op-code commands switch at slot boundaries along a smoothstep ramp of half-width ``tau`` [s]
  (:func:`smooth_opcode_command`);
- contact with the penetration depth replaced by a softplus of width ``contact_width`` [m]
  (:func:`smooth_contact_force`).
"""

from __future__ import annotations

import warp as wp

from crawlies.kernels.control import CONTROL_OPCODES, Control, channel_command, loop_phase, opcode_slot
from crawlies.kernels.model import Model
from crawlies.kernels.physics import (
    SimParams,
    angular_force,
    claw_force,
    friction_force,
    ground_normal,
    integrate_node,
    penetration,
    spring_force,
)
from crawlies.kernels.step import control_time, muscle_natural_next, muscle_power, node_in_bounds, torque_power

#: Logistic arguments are clamped to this magnitude so neither exp nor its adjoint overflows (smooth contact).
_LOGIT_LIMIT = wp.constant(30.0)


@wp.func
def logistic(x: float):
    return 1.0 / (1.0 + wp.exp(-wp.clamp(x, -_LOGIT_LIMIT, _LOGIT_LIMIT)))


@wp.func
def softplus(x: float):
    return wp.max(x, 0.0) + wp.log(1.0 + wp.exp(-wp.abs(x)))


# -- control -----------------------------------------------------------------------------------------
@wp.func
def opcode_table_value(m: Model, c: Control, w: int, g: int, slot: int, later: bool):
    """Command of global channel g in row ``slot`` of world w's first-loop or later-loop table."""
    chan0 = m.world_channel_start[w]
    row = c.op_table_start[w] + slot * (m.world_channel_start[w + 1] - chan0) + (g - chan0)
    if later:
        return c.op_steady[row]
    return c.op_first[row]


@wp.func
def smooth_ramp(x: float, half_width: float):
    """0 for x ≤ -half_width, 1 for x ≥ half_width, smoothstep (C¹) in between."""
    s = wp.clamp((x + half_width) / (2.0 * half_width), 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


@wp.func
def slot_duration(slot_start: wp.array(dtype=wp.float32), k0: int, n: int, period: float, j: int):
    """Duration [s] of slot j of the program whose n slot starts begin at k0 (loop period [s])."""
    end = period
    if j + 1 < n:
        end = slot_start[k0 + j + 1]
    return end - slot_start[k0 + j]


@wp.func
def slot_neighbours(slot_start: wp.array(dtype=wp.float32), k0: int, n: int, period: float, slot: int,
                    later: bool):
    """The slots around ``slot`` whose commands its boundary ramps blend, and the durations [s] that set the
    ramp widths: (previous slot, or -1 in the first loop's slot 0, whose commands start from 0; next slot;
    whether the next slot's row is a later-loop one; previous, own and next duration). The previous slot
    is in the same loop's table as ``slot`` (the last slot of the previous loop for slot 0); after the last
    slot comes the next loop's slot 0. Without a previous slot, its duration is the slot's own."""
    d_cur = slot_duration(slot_start, k0, n, period, slot)
    j_prev = int(-1)
    d_prev = d_cur
    if slot > 0:
        j_prev = slot - 1
    elif later:
        j_prev = n - 1
    if j_prev >= 0:
        d_prev = slot_duration(slot_start, k0, n, period, j_prev)
    j_next = slot + 1
    next_later = later
    if j_next >= n:
        j_next = 0
        next_later = True
    return j_prev, j_next, next_later, d_prev, d_cur, slot_duration(slot_start, k0, n, period, j_next)


@wp.func
def smooth_opcode_command(m: Model, c: Control, w: int, g: int, t: float, tau: float):
    """Op-code command whose switch at each slot boundary is a smoothstep ramp of half-width ≤ tau [s].

    Inside slot k at loop phase φ: u = cur + (cur − prev)(r((φ − start)/h₀) − 1) + (next − cur) r((φ − end)/h₁),
    with h = min(tau, half of either neighbouring slot). The ramps of one slot never overlap, so u is
    continuous (C¹) in time and in the slot starts and period (hence the durations), and is the hard
    table value away from the boundaries. The phase is t − floor(t / period) · period: a longer period
    also delays every later loop, as in the forward path.
    """
    slot, later = opcode_slot(c, w, t)
    k0 = c.op_world_start[w]
    n = c.op_world_start[w + 1] - k0
    period = c.op_period[w]
    _loop, phase = loop_phase(period, t)
    j_prev, j_next, next_later, d_prev, d_cur, d_next = slot_neighbours(c.op_slot_start, k0, n, period, slot, later)
    cur = opcode_table_value(m, c, w, g, slot, later)
    prev = float(0.0)  # commands start at 0 before the first slot
    if j_prev >= 0:
        prev = opcode_table_value(m, c, w, g, j_prev, later)
    nxt = opcode_table_value(m, c, w, g, j_next, next_later)
    start = c.op_slot_start[k0 + slot]
    h_start = wp.min(tau, 0.5 * wp.min(d_prev, d_cur))
    h_end = wp.min(tau, 0.5 * wp.min(d_cur, d_next))
    u = cur + (cur - prev) * (smooth_ramp(phase - start, h_start) - 1.0)
    u = u + (nxt - cur) * smooth_ramp(phase - (start + d_cur), h_end)
    return wp.clamp(u, -1.0, 1.0)


@wp.kernel
def commands_kernel(
    # model
    m: Model,
    channel_world: wp.array(dtype=wp.int32),
    # control
    c: Control,
    p: SimParams,
    tau: float,
    start: int,
    # out
    command_out: wp.array2d(dtype=wp.float32),
):
    # Controllers here are open loop, so a whole segment's commands come from one launch over (row, channel).
    row, g = wp.tid()
    w = channel_world[g]
    step = start + row
    # Held between control steps, evaluated at the same float32 time as in the fused kernel.
    t = control_time(p, step)
    u = float(0.0)
    if c.kind == CONTROL_OPCODES and tau > 0.0:
        u = smooth_opcode_command(m, c, w, g, t, tau)
    else:
        slot = int(0)
        later = False
        if c.kind == CONTROL_OPCODES:
            slot, later = opcode_slot(c, w, t)
        u = channel_command(m, c, w, g, t, slot, later, 1.0, 0.0, 0.0, 0.0)
    command_out[row, g] = u


# -- forces ------------------------------------------------------------------------------------------
@wp.kernel
def springs_kernel(
    # model
    m: Model,
    spring_world: wp.array(dtype=wp.int32),
    p: SimParams,
    # state in
    q: wp.array2d(dtype=wp.vec3),
    qd: wp.array2d(dtype=wp.vec3),
    command: wp.array2d(dtype=wp.float32),
    row: int,
    # out
    natural: wp.array2d(dtype=wp.float32),  # reads row, writes row + 1
    force: wp.array2d(dtype=wp.vec3),
    power: wp.array2d(dtype=wp.float32),
):
    i = wp.tid()
    w = spring_world[i]
    a = m.spring_a[i]
    b = m.spring_b[i]
    ch = m.spring_channel[i]
    length = natural[row, i]
    if ch >= 0:
        length = muscle_natural_next(
            length,
            command[row, m.world_channel_start[w] + ch],
            m.spring_rest_length[i],
            m.spring_min_ratio[i],
            m.spring_max_ratio[i],
            m.spring_time_constant[i],
            p.dt,
        )
    natural[row + 1, i] = length
    fa, rel_v = spring_force(q[row, a], q[row, b], qd[row, a], qd[row, b], length, m.spring_stiffness[i],
                             m.spring_damping[i], m.spring_max_force[i])
    wp.atomic_add(force, row, a, fa)
    wp.atomic_sub(force, row, b, fa)
    if ch >= 0:
        wp.atomic_add(power, row, w, muscle_power(fa, rel_v))


@wp.kernel
def angular_kernel(
    # model
    m: Model,
    angular_world: wp.array(dtype=wp.int32),
    # state in
    q: wp.array2d(dtype=wp.vec3),
    qd: wp.array2d(dtype=wp.vec3),
    command: wp.array2d(dtype=wp.float32),
    row: int,
    # out
    force: wp.array2d(dtype=wp.vec3),
    power: wp.array2d(dtype=wp.float32),
):
    i = wp.tid()
    w = angular_world[i]
    a = m.angular_a[i]
    b = m.angular_b[i]
    c = m.angular_c[i]
    target = m.angular_target[i]
    ch = m.angular_channel[i]
    if ch >= 0:
        target = target + wp.clamp(command[row, m.world_channel_start[w] + ch], -1.0, 1.0) * m.angular_range[i]
    fa, fc, power_of_torque = angular_force(q[row, a], q[row, b], q[row, c], qd[row, a], qd[row, b], qd[row, c], target,
                                         m.angular_stiffness[i], m.angular_damping[i], m.angular_max_torque[i],
                                         m.world_dims[w])
    wp.atomic_add(force, row, a, fa)
    wp.atomic_add(force, row, c, fc)
    wp.atomic_sub(force, row, b, fa + fc)
    if ch >= 0:
        wp.atomic_add(power, row, w, torque_power(power_of_torque))


@wp.kernel
def claws_kernel(
    # model
    m: Model,
    claw_world: wp.array(dtype=wp.int32),
    p: SimParams,
    # state in
    q: wp.array2d(dtype=wp.vec3),
    qd: wp.array2d(dtype=wp.vec3),
    command: wp.array2d(dtype=wp.float32),
    row: int,
    # out (grip and anchor: read row, write row + 1)
    grip: wp.array2d(dtype=wp.int32),
    anchor: wp.array2d(dtype=wp.vec3),
    force: wp.array2d(dtype=wp.vec3),
):
    k = wp.tid()
    w = claw_world[k]
    node = m.claw_node[k]
    closed = command[row, m.world_channel_start[w] + m.claw_channel[k]] > 0.0
    f, new_anchor, gripping = claw_force(p, q[row, node], qd[row, node], anchor[row, k], grip[row, k], closed,
                                         m.node_radius[node], m.claw_stiffness[k], m.claw_damping[k],
                                         m.claw_strength[k])
    wp.atomic_add(force, row, node, f)
    grip[row + 1, k] = gripping
    anchor[row + 1, k] = new_anchor


# -- integration -------------------------------------------------------------------------------------
@wp.func
def smooth_contact_force(p: SimParams, q: wp.vec3, qd: wp.vec3, mass: float, radius: float, mu: float, width: float):
    """:func:`~crawlies.kernels.physics.contact_force` with depth → width · softplus(depth / width) [N].

    The normal force, its damping (gated by σ(depth / width)) and the friction it bounds then vary
    smoothly through touchdown and lift-off instead of switching on at depth 0.
    """
    x = penetration(p, q, radius) / width
    n = ground_normal(p, q[0])
    vn = wp.dot(qd, n)
    fn = wp.max(mass * (p.ground_stiffness * width * softplus(x) - p.ground_damping * vn * logistic(x)), 0.0)
    return n * fn + friction_force(p, qd - n * vn, fn, mass, mu)


@wp.kernel
def integrate_kernel(
    # model
    m: Model,
    node_world: wp.array(dtype=wp.int32),
    p: SimParams,
    p_no_contact: SimParams,
    contact_width: float,
    step: int,
    # state in
    force: wp.array2d(dtype=wp.vec3),
    row: int,
    # out (q, qd: read row, write row + 1)
    q: wp.array2d(dtype=wp.vec3),
    qd: wp.array2d(dtype=wp.vec3),
    com_sum: wp.array2d(dtype=wp.float32),  # Σ mass · y [kg m] per world, row + 1
    failed_step: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    w = node_world[i]
    mass = m.node_mass[i]
    x = q[row, i]
    v = qd[row, i]
    if failed_step[w] < step:  # a failed world is frozen, as in the fused kernel
        q[row + 1, i] = x
        qd[row + 1, i] = v
        return
    x_new = x
    v_new = v
    if contact_width > 0.0:
        # The smoothed contact replaces the forward law; integrate_node then adds gravity and drag only.
        f = force[row, i] + smooth_contact_force(p, x, v, mass, m.node_radius[i], m.node_friction[i], contact_width)
        x_new, v_new = integrate_node(p_no_contact, x, v, f, mass, m.node_radius[i], m.node_friction[i],
                                      m.world_dims[w])
    else:
        x_new, v_new = integrate_node(p, x, v, force[row, i], mass, m.node_radius[i], m.node_friction[i],
                                      m.world_dims[w])
    if node_in_bounds(p, x_new, v_new):
        q[row + 1, i] = x_new
        qd[row + 1, i] = v_new
        wp.atomic_add(com_sum, row + 1, w, mass * x_new[1])
    else:
        q[row + 1, i] = x
        qd[row + 1, i] = v
        wp.atomic_min(failed_step, w, step)

