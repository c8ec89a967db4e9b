"""What a step does besides the force laws, as ``@wp.func``'s every rollout path calls.

The force laws are :mod:`crawlies.kernels.physics`. Around them each step also lags the muscles toward
their commands, evaluates the controller on its control steps (with the sensors the expression trees
read), adds the actuators' work and checks that the world is still sane. Those pieces are written once
here and called by every forward backend (:mod:`crawlies.kernels.backends`, the generated unrolled source
included) and by the differentiable path (:mod:`crawlies.kernels.gradient.step_kernels`); the hand-written adjoints
(:mod:`crawlies.kernels.gradient.adjoints`) are the one deliberate mirror.

They take values, not the model or state structs: on the CPU a function that takes those structs by value
costs more than the physics itself, and the tiled and unrolled kernels keep their state in registers.
"""

from __future__ import annotations

import warp as wp

from crawlies.kernels.physics import SimParams, penetration


# -- command lag ---------------------------------------------------------------------------------------
@wp.func
def muscle_target_ratio(command: float, min_ratio: float, max_ratio: float):
    """Commanded natural length / rest length: 1 at command 0, ``max_ratio`` at +1, ``min_ratio`` at -1."""
    u = wp.clamp(command, -1.0, 1.0)
    if u >= 0.0:
        return 1.0 + u * (max_ratio - 1.0)
    return 1.0 + u * (1.0 - min_ratio)


@wp.func
def muscle_natural_next(
    natural: float, command: float, rest: float, min_ratio: float, max_ratio: float, time_constant: float, dt: float
):
    """Natural length [m] after one step of first-order activation toward the commanded length.

    Backward-Euler discretisation of the lag: stable for any dt and free of exp.
    """
    target = muscle_target_ratio(command, min_ratio, max_ratio) * rest
    return natural + (dt / (time_constant + dt)) * (target - natural)


# -- control steps -------------------------------------------------------------------------------------
@wp.func
def control_due(p: SimParams, step: int):
    """Whether the controller is evaluated before step ``step`` (every ``control_every`` steps)."""
    return step % p.control_every == 0


@wp.func
def control_time(p: SimParams, step: int):
    """Time [s] the controller sees at step ``step``: that of the last control step, in float32 as every path
    computes it, so commands held between control steps are the ones evaluated then."""
    return float(step - step % p.control_every) * p.dt


# -- sensors (read by expression trees) ------------------------------------------------------------------
@wp.func
def spring_sensor(p: SimParams, qa: wp.vec3, qb: wp.vec3, rest: float, radius_a: float, radius_b: float):
    """(length / rest length, 1 if either end touches the ground else 0) of a muscle."""
    ratio = wp.length(qb - qa) / rest
    contact = float(0.0)
    if wp.max(penetration(p, qa, radius_a), penetration(p, qb, radius_b)) > 0.0:
        contact = 1.0
    return ratio, contact


@wp.func
def angular_sensor(qa: wp.vec3, qc: wp.vec3, rest_a: wp.vec3, rest_c: wp.vec3):
    """Span between an angular spring's arm ends relative to its span at rest."""
    return wp.length(qa - qc) / wp.length(rest_a - rest_c)


@wp.func
def claw_sensor(p: SimParams, q: wp.vec3, radius: float, grip: int):
    """(0 while gripping else 1, 1 if within the contact margin of the ground else 0) of a claw."""
    ratio = float(1.0)
    contact = float(0.0)
    if penetration(p, q, radius) > -p.claw_contact_margin:
        contact = 1.0
    if grip != 0:
        ratio = 0.0
    return ratio, contact


@wp.func
def foot_load(p: SimParams, q: wp.vec3, radius: float, node_mass: float, world_mass: float):
    """Ground load on a foot as a share of the body's weight: the elastic part of its contact force,
    node mass × ground stiffness × depth, over world mass × g (0 when the foot is clear)."""
    depth = wp.max(penetration(p, q, radius), 0.0)
    return depth * p.ground_stiffness * node_mass / (world_mass * wp.max(p.gravity, 1.0e-6))


@wp.func
def body_tilt(head: wp.vec3, tail: wp.vec3, rest_tilt: float):
    """Pitch [rad] of the tail → head axis above the horizontal, relative to its pitch at rest."""
    d = head - tail
    return wp.atan2(d[1], wp.sqrt(d[0] * d[0] + d[2] * d[2])) - rest_tilt


# -- work ------------------------------------------------------------------------------------------------
@wp.func
def muscle_power(force: wp.vec3, rate: float):
    """Mechanical power magnitude [W] of a muscle pulling with ``force`` [N] while changing length at ``rate``."""
    return wp.abs(wp.length(force) * rate)


@wp.func
def torque_power(power: float):
    """Mechanical power magnitude [W] of an actuated angular spring whose torque does ``power`` [W]."""
    return wp.abs(power)


@wp.func
def add_work(work: float, power: float, p: SimParams):
    """Work [J] after a step at actuator power ``power`` [W]."""
    return work + power * p.dt


# -- failure ---------------------------------------------------------------------------------------------
@wp.func
def node_in_bounds(p: SimParams, q: wp.vec3, qd: wp.vec3):
    """Whether a node's new position and velocity are inside the sane bound (a NaN is not)."""
    return wp.dot(q, q) < p.max_distance * p.max_distance and wp.dot(qd, qd) < p.max_speed * p.max_speed


@wp.func
def world_fails(out_of_bounds: bool, mass_height_sum: float):
    """Whether a world fails this step: a node left the bound, or its Σ mass · height [kg m] is not finite
    (which backs up the bound's NaN test under fast-math)."""
    return out_of_bounds or not wp.isfinite(mass_height_sum)


# -- recording -------------------------------------------------------------------------------------------
@wp.func
def frame_after(step: int, every: int):
    """Frame that receives the state after step ``step`` when recording every ``every`` steps, or -1."""
    if every > 0 and (step + 1) % every == 0:
        return (step + 1) / every
    return -1
