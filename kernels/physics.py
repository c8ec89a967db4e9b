"""The force laws as ``@wp.func``'s, shared by every rollout path; the simulation's parameters and state.

The laws take values, not the model: springs (with a force cap), angular springs (with a torque cap),
ground contact with regularised Coulomb friction over the terrain, claws, and the semi-implicit Euler update
of one node (:func:`integrate_node`, which adds contact, gravity and drag). What a step does besides them
(muscle lag, control clock, sensors, work, the failure bound) is :mod:`crawlies.kernels.step`; how the laws
are put together for a world is each backend's (:mod:`crawlies.kernels.backends`).
"""

from __future__ import annotations

import warp as wp

from crawlies.kernels.options import TERRAIN_KINDS, SimOptions

TWO_PI = wp.constant(6.283185307179586)


@wp.struct
class SimParams:
    """Device copy of :class:`~crawlies.kernels.options.SimOptions` (same units)."""

    dt: float
    gravity: float
    air_damping: float
    ground_stiffness: float
    ground_damping: float
    ground_friction: float
    friction_velocity: float
    claw_contact_margin: float
    max_distance: float
    max_speed: float
    control_every: int
    terrain_kind: int  # index into TERRAIN_KINDS
    terrain_angle: float
    terrain_height: float
    terrain_position: float
    terrain_width: float


def sim_params(options: SimOptions) -> SimParams:
    p = SimParams()
    for name in (
        "dt",
        "gravity",
        "air_damping",
        "ground_stiffness",
        "ground_damping",
        "ground_friction",
        "friction_velocity",
        "claw_contact_margin",
        "max_distance",
        "max_speed",
    ):
        setattr(p, name, float(getattr(options, name)))
    p.control_every = int(options.control_every)
    t = options.terrain
    p.terrain_kind = TERRAIN_KINDS.index(t.kind)
    p.terrain_angle = float(t.angle)
    p.terrain_height = float(t.height)
    p.terrain_position = float(t.position)
    p.terrain_width = float(t.width)
    return p


@wp.struct
class State:
    """Mutable per-world buffers (flat over worlds like the model)."""

    node_q: wp.array(dtype=wp.vec3)  # position [m]
    node_qd: wp.array(dtype=wp.vec3)  # velocity [m/s]
    node_f: wp.array(dtype=wp.vec3)  # force accumulator [N]
    spring_natural: wp.array(dtype=wp.float32)  # current natural length [m]
    claw_anchor: wp.array(dtype=wp.vec3)  # grip point [m]
    claw_grip: wp.array(dtype=wp.int32)  # 1 while gripping
    channel_command: wp.array(dtype=wp.float32)  # current command per channel
    channel_lag: wp.array(dtype=wp.float32)  # CPG phase held back by contact feedback per channel [rad]
    world_failed: wp.array(dtype=wp.int32)
    world_failed_step: wp.array(dtype=wp.int32)
    world_work: wp.array(dtype=wp.float32)  # positive mechanical work of actuators [J]
    world_com_max_y: wp.array(dtype=wp.float32)  # peak centre-of-mass height [m]


# -- ground --------------------------------------------------------------------------------------------
@wp.func
def ground_height(p: SimParams, x: float):
    if p.terrain_kind == 1:
        return wp.tan(p.terrain_angle) * wp.max(x, 0.0)
    if p.terrain_kind == 2:
        return p.terrain_height / (1.0 + wp.exp(-(x - p.terrain_position) / p.terrain_width))
    return 0.0


@wp.func
def ground_slope(p: SimParams, x: float):
    """dh/dx of :func:`ground_height`."""
    if p.terrain_kind == 1:
        if x > 0.0:
            return wp.tan(p.terrain_angle)
        return 0.0
    if p.terrain_kind == 2:
        s = 1.0 / (1.0 + wp.exp(-(x - p.terrain_position) / p.terrain_width))
        return p.terrain_height * s * (1.0 - s) / p.terrain_width
    return 0.0


@wp.func
def ground_normal(p: SimParams, x: float):
    if p.terrain_kind == 0:
        return wp.vec3(0.0, 1.0, 0.0)
    return wp.normalize(wp.vec3(-ground_slope(p, x), 1.0, 0.0))


@wp.func
def penetration(p: SimParams, q: wp.vec3, radius: float):
    """Depth [m] of a node sphere below the ground, measured along the normal (negative = clear)."""
    if p.terrain_kind == 0:
        return radius - q[1]
    n = ground_normal(p, q[0])
    return (ground_height(p, q[0]) + radius - q[1]) * n[1]


# -- forces ------------------------------------------------------------------------------------------
@wp.func
def saturate(x: float, limit: float):
    """``x`` with its magnitude capped at ``limit`` > 0. ``limit = inf`` returns ``x`` bit for bit, and a NaN
    passes through (so a blown-up world is still flagged), which ``clamp`` would not guarantee."""
    if wp.abs(x) > limit:
        return wp.sign(x) * limit
    return x


@wp.func
def spring_force(
    qa: wp.vec3, qb: wp.vec3, va: wp.vec3, vb: wp.vec3, natural: float, stiffness: float, damping: float,
    max_force: float,
):
    """Force on node a [N] (node b gets the opposite) and the rate of length change [m/s].

    The force's magnitude (elastic plus damping) is capped at ``max_force`` (``inf``: no cap).
    """
    d = qb - qa
    length = wp.length(d)
    direction = d / wp.max(length, 1.0e-9)
    rel_v = wp.dot(vb - va, direction)
    f = saturate(stiffness * (length - natural) + damping * rel_v, max_force)
    return direction * f, rel_v


@wp.func
def joint_angle(u: wp.vec3, v: wp.vec3, dims: int):
    """Angle between arms u and v (2D: signed in [0, 2π); 3D: unsigned) and its gradients."""
    theta = float(0.0)
    gu = wp.vec3(0.0)
    gv = wp.vec3(0.0)
    if dims == 2:
        lu2 = wp.max(u[0] * u[0] + u[1] * u[1], 1.0e-12)
        lv2 = wp.max(v[0] * v[0] + v[1] * v[1], 1.0e-12)
        theta = wp.atan2(u[0] * v[1] - u[1] * v[0], u[0] * v[0] + u[1] * v[1])
        if theta < 0.0:
            theta = theta + TWO_PI
        gu = wp.vec3(u[1] / lu2, -u[0] / lu2, 0.0)
        gv = wp.vec3(-v[1] / lv2, v[0] / lv2, 0.0)
    else:
        lu = wp.length(u)
        lv = wp.length(v)
        uh = u / lu
        vh = v / lv
        c = wp.clamp(wp.dot(uh, vh), -1.0, 1.0)
        theta = wp.acos(c)
        sn = wp.sqrt(wp.max(1.0 - c * c, 0.0))
        if sn > 1.0e-6:
            gu = (uh * c - vh) / (lu * sn)
            gv = (vh * c - uh) / (lv * sn)
    return theta, gu, gv


@wp.func
def angular_force(
    qa: wp.vec3,
    qb: wp.vec3,
    qc: wp.vec3,
    va: wp.vec3,
    vb: wp.vec3,
    vc: wp.vec3,
    target: float,
    stiffness: float,
    damping: float,
    max_torque: float,
    dims: int,
):
    """Forces [N] on the arm ends a and c (the vertex b gets minus their sum) and the torque power [W].

    The torque's magnitude (elastic plus damping) is capped at ``max_torque`` (``inf``: no cap).
    """
    theta, gu, gv = joint_angle(qa - qb, qc - qb, dims)
    theta_dot = wp.dot(gu, va - vb) + wp.dot(gv, vc - vb)
    torque = saturate(-stiffness * (theta - target) - damping * theta_dot, max_torque)
    return gu * torque, gv * torque, torque * theta_dot


@wp.func
def friction_force(p: SimParams, vt: wp.vec3, fn: float, mass: float, mu: float):
    """Regularised Coulomb friction [N] on a node sliding at tangential velocity ``vt`` under normal force
    ``fn``: μ · fn · |vt| / √(|vt|² + v₀²) against the motion (v₀: ``friction_velocity``)."""
    speed = wp.length(vt)
    ft_mag = mu * p.ground_friction * fn * speed / wp.sqrt(speed * speed + p.friction_velocity * p.friction_velocity)
    # Friction may stop a node within a step but never reverse it (keeps small regularisation stable).
    ft_mag = wp.min(ft_mag, mass * speed / p.dt)
    ft = wp.vec3(0.0)
    if speed > 0.0:
        ft = -vt * (ft_mag / speed)
    return ft


@wp.func
def contact_force(p: SimParams, q: wp.vec3, qd: wp.vec3, mass: float, radius: float, mu: float):
    """Penalty normal force with damping plus regularised Coulomb friction [N]."""
    depth = penetration(p, q, radius)
    if depth <= 0.0:
        return wp.vec3(0.0)
    n = ground_normal(p, q[0])
    vn = wp.dot(qd, n)
    fn = wp.max(mass * (p.ground_stiffness * depth - p.ground_damping * vn), 0.0)
    return n * fn + friction_force(p, qd - n * vn, fn, mass, mu)


@wp.func
def claw_force(p: SimParams, q: wp.vec3, qd: wp.vec3, anchor: wp.vec3, grip: int, closed: bool, radius: float,
               stiffness: float, damping: float, strength: float):
    """One claw's grip law: (force on its node [N], new anchor [m], new grip flag).

    An open claw lets go; a closed one grips where it touches the ground (within the contact margin)
    and is then held by an anchor spring; beyond ``strength`` the grip point slides so the spring
    carries exactly the strength.
    """
    f = wp.vec3(0.0)
    if not closed:
        return f, anchor, 0
    if grip == 0:
        if penetration(p, q, radius) <= -p.claw_contact_margin:
            return f, anchor, 0
        grip = 1
        anchor = q
    stretch = q - anchor
    f = -stretch * stiffness - qd * damping
    fmag = wp.length(f)
    if fmag > strength:
        f = f * (strength / fmag)
        sl = wp.length(stretch)
        if sl > 0.0:
            anchor = q - stretch * (wp.min(sl, strength / stiffness) / sl)
    return f, anchor, grip


# -- integration -------------------------------------------------------------------------------------
@wp.func
def integrate_node(
    p: SimParams, q: wp.vec3, qd: wp.vec3, f_internal: wp.vec3, mass: float, radius: float, friction: float, dims: int
):
    """Add contact, gravity and drag to a node's internal force; return its semi-implicit Euler update."""
    f = f_internal + contact_force(p, q, qd, mass, radius, friction)
    f = f + wp.vec3(0.0, -p.gravity * mass, 0.0) - qd * (p.air_damping * mass)
    qd_new = qd + f * (p.dt / mass)
    if dims == 2:
        qd_new = wp.vec3(qd_new[0], qd_new[1], 0.0)
    return qd_new * p.dt + q, qd_new
