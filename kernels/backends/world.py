"""One world's step over the flat model arrays, for the backends that give a thread a whole world.

:func:`step_world` advances world w by one semi-implicit Euler step: forces (springs, angular springs,
claws; ground contact, gravity and drag in :func:`~crawlies.kernels.physics.integrate_node`) →
velocities → positions, then the failure check. A thread owns its world, so forces are accumulated
without contention. The fused and per-step backends call it; the unrolled and tiled ones spell the same
sequence over registers and tiles.
"""

from __future__ import annotations

import warp as wp

from crawlies.kernels.backends.contract import no_frames, no_values
from crawlies.kernels.model import Model
from crawlies.kernels.physics import SimParams, State, angular_force, claw_force, integrate_node, spring_force
from crawlies.kernels.step import (
    add_work,
    frame_after,
    muscle_natural_next,
    muscle_power,
    node_in_bounds,
    torque_power,
    world_fails,
)


@wp.struct
class Recorder:
    """Device view of a :class:`~crawlies.kernels.backends.contract.Recording` (frame 0 = initial state)."""

    every: int  # 0 disables recording
    full: int  # 1: also muscle lengths, commands and grips (else those arrays are placeholders)
    node_q: wp.array2d(dtype=wp.vec3)  # (frames, node_count)
    spring_length: wp.array2d(dtype=wp.float32)  # (frames, spring_count), length / rest length
    channel_command: wp.array2d(dtype=wp.float32)  # (frames, channel_count)
    claw_grip: wp.array2d(dtype=wp.float32)  # (frames, claw_count)


@wp.func
def record_world(m: Model, s: State, r: Recorder, w: int, frame: int):
    for i in range(m.world_node_start[w], m.world_node_start[w + 1]):
        r.node_q[frame, i] = s.node_q[i]
    if r.full == 0:
        return
    for i in range(m.world_spring_start[w], m.world_spring_start[w + 1]):
        d = s.node_q[m.spring_b[i]] - s.node_q[m.spring_a[i]]
        r.spring_length[frame, i] = wp.length(d) / m.spring_rest_length[i]
    for g in range(m.world_channel_start[w], m.world_channel_start[w + 1]):
        r.channel_command[frame, g] = s.channel_command[g]
    for k in range(m.world_claw_start[w], m.world_claw_start[w + 1]):
        r.claw_grip[frame, k] = float(s.claw_grip[k])


@wp.func
def record_after(m: Model, s: State, r: Recorder, w: int, step: int):
    """Record world w's state after step ``step`` if that step ends a frame."""
    frame = frame_after(step, r.every)
    if frame >= 0:
        record_world(m, s, r, w, frame)


@wp.func
def spring_forces(m: Model, s: State, p: SimParams, i: int, chan0: int):
    """Advance muscle i's activation, accumulate spring i's force; return the actuator power [W]."""
    a = m.spring_a[i]
    b = m.spring_b[i]
    ch = m.spring_channel[i]
    natural = s.spring_natural[i]
    if ch >= 0:
        natural = muscle_natural_next(
            natural,
            s.channel_command[chan0 + ch],
            m.spring_rest_length[i],
            m.spring_min_ratio[i],
            m.spring_max_ratio[i],
            m.spring_time_constant[i],
            p.dt,
        )
        s.spring_natural[i] = natural
    fa, rel_v = spring_force(
        s.node_q[a], s.node_q[b], s.node_qd[a], s.node_qd[b], natural, m.spring_stiffness[i], m.spring_damping[i],
        m.spring_max_force[i],
    )
    wp.atomic_add(s.node_f, a, fa)
    wp.atomic_sub(s.node_f, b, fa)
    if ch >= 0:
        return muscle_power(fa, rel_v)
    return 0.0


@wp.func
def angular_forces(m: Model, s: State, i: int, dims: int, chan0: int):
    """Accumulate angular spring i's forces; return the actuator power magnitude [W]."""
    a = m.angular_a[i]
    b = m.angular_b[i]
    c = m.angular_c[i]
    target = m.angular_target[i]
    ch = m.angular_channel[i]
    if ch >= 0:
        target = target + wp.clamp(s.channel_command[chan0 + ch], -1.0, 1.0) * m.angular_range[i]
    fa, fc, power = angular_force(
        s.node_q[a],
        s.node_q[b],
        s.node_q[c],
        s.node_qd[a],
        s.node_qd[b],
        s.node_qd[c],
        target,
        m.angular_stiffness[i],
        m.angular_damping[i],
        m.angular_max_torque[i],
        dims,
    )
    wp.atomic_add(s.node_f, a, fa)
    wp.atomic_add(s.node_f, c, fc)
    wp.atomic_sub(s.node_f, b, fa + fc)
    if ch >= 0:
        return torque_power(power)
    return 0.0


@wp.func
def claw_update(m: Model, s: State, p: SimParams, k: int, chan0: int):
    """Grip, hold or release claw k (see :func:`~crawlies.kernels.physics.claw_force`); accumulate its force."""
    node = m.claw_node[k]
    closed = s.channel_command[chan0 + m.claw_channel[k]] > 0.0
    f, anchor, grip = claw_force(p, s.node_q[node], s.node_qd[node], s.claw_anchor[k], s.claw_grip[k], closed,
                                 m.node_radius[node], m.claw_stiffness[k], m.claw_damping[k], m.claw_strength[k])
    s.claw_anchor[k] = anchor
    s.claw_grip[k] = grip
    wp.atomic_add(s.node_f, node, f)


@wp.func
def accumulate_forces(m: Model, s: State, p: SimParams, w: int):
    """Zero, then accumulate every internal force of world w; return the actuator power [W]."""
    chan0 = m.world_channel_start[w]
    dims = m.world_dims[w]
    for i in range(m.world_node_start[w], m.world_node_start[w + 1]):
        s.node_f[i] = wp.vec3(0.0)
    power = float(0.0)
    for i in range(m.world_spring_start[w], m.world_spring_start[w + 1]):
        power += spring_forces(m, s, p, i, chan0)
    for i in range(m.world_angular_start[w], m.world_angular_start[w + 1]):
        power += angular_forces(m, s, i, dims, chan0)
    for k in range(m.world_claw_start[w], m.world_claw_start[w + 1]):
        claw_update(m, s, p, k, chan0)
    return power


@wp.func
def integrate_nodes(m: Model, s: State, p: SimParams, w: int):
    """Contact, gravity and drag, then the semi-implicit Euler update; return (failed, COM height)."""
    dims = m.world_dims[w]
    out = bool(False)
    com_y = float(0.0)
    for i in range(m.world_node_start[w], m.world_node_start[w + 1]):
        mass = m.node_mass[i]
        q_new, qd_new = integrate_node(
            p, s.node_q[i], s.node_qd[i], s.node_f[i], mass, m.node_radius[i], m.node_friction[i], dims
        )
        if node_in_bounds(p, q_new, qd_new):
            s.node_q[i] = q_new
            s.node_qd[i] = qd_new
            com_y += mass * q_new[1]
        else:
            out = True
    return world_fails(out, com_y), com_y / m.world_mass[w]


@wp.func
def step_world(m: Model, s: State, p: SimParams, w: int, step: int):
    """Advance world w by one step (no-op once it has failed)."""
    if s.world_failed[w] != 0:
        return
    power = accumulate_forces(m, s, p, w)
    s.world_work[w] = add_work(s.world_work[w], power, p)
    failed, com_y = integrate_nodes(m, s, p, w)
    if failed:
        s.world_failed[w] = 1
        s.world_failed_step[w] = step
    else:
        s.world_com_max_y[w] = wp.max(s.world_com_max_y[w], com_y)


def device_recorder(record, device: str) -> Recorder:
    """The :class:`Recorder` a kernel writes ``record`` (a Recording, or ``None``) through."""
    r = Recorder()
    r.every, r.full = (0, 0) if record is None else (int(record.every), int(record.full))
    r.node_q = no_frames(device) if record is None else record.node_q
    full = record is not None and record.full
    for name in ("spring_length", "channel_command", "claw_grip"):  # unwritten placeholders unless full
        setattr(r, name, getattr(record, name) if full else no_values(device))
    return r
