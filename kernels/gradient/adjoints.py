"""Hand-written adjoint kernels of the differentiable rollout's hottest per-step kernels.

Warp's generated adjoint of a kernel replays the kernel's forward arithmetic, then differentiates it
statement by statement through every struct field and address it touched; on the CPU that costs 3–4×
the forward (benchmarks/diff.md). For the two kernels that dominate a CPU gradient — the spring law
(with the muscle activation lag and the actuator power) and the CPG commands — this module writes the
reverse pass directly: one closed-form chain rule per element, arrays passed without the ``Model`` /
``Control`` structs, and for the commands one thread per channel that sums its adjoints over the
segment's rows instead of one atomic add per (row, channel).

The ``"replay"`` engine of :mod:`crawlies.kernels.gradient.engines` launches these in place of the generated
adjoints of :func:`~crawlies.kernels.gradient.step_kernels.springs_kernel` and
:func:`~crawlies.kernels.gradient.step_kernels.commands_kernel` (CPG); the ``"tape"`` engine keeps Warp's generated
ones, so the two engines check each other (tests/test_diff_adjoints.py also checks every function here
against central differences and against Warp's generated adjoint).

Conventions follow Warp's generated adjoints at kinks: ``clamp`` passes the gradient inside its bounds,
``abs`` takes the sign of its argument (+ at 0), ``length`` has no gradient at 0.
"""

from __future__ import annotations

import warp as wp

from crawlies.kernels.control import loop_phase, slot_at
from crawlies.kernels.gradient.step_kernels import slot_neighbours
from crawlies.kernels.physics import TWO_PI, SimParams, integrate_node, saturate
from crawlies.kernels.step import muscle_natural_next, node_in_bounds


@wp.func
def spring_force_adjoint(
    qa: wp.vec3,
    qb: wp.vec3,
    va: wp.vec3,
    vb: wp.vec3,
    natural: float,
    stiffness: float,
    damping: float,
    max_force: float,
    adj_force: wp.vec3,
    adj_rel_v: float,
):
    """Reverse pass of :func:`~crawlies.kernels.physics.spring_force`.

    Given d L / d (force on a [1/N], rate of length change [s/m]), return d L / d (qb − qa) [1/m],
    d L / d (vb − va) [s/m] and d L / d natural [1/m]; node a gets minus the first two, node b plus.
    A force held at ``max_force`` has no gradient through its magnitude, only through its direction.
    """
    d = qb - qa
    length = wp.length(d)
    clamped = wp.max(length, 1.0e-9)
    direction = d / clamped
    dv = vb - va
    rel_v = wp.dot(dv, direction)
    raw = stiffness * (length - natural) + damping * rel_v
    magnitude = saturate(raw, max_force)
    adj_magnitude = wp.dot(adj_force, direction)
    if wp.abs(raw) > max_force:
        adj_magnitude = 0.0
    adj_rv = adj_rel_v + damping * adj_magnitude
    adj_direction = adj_force * magnitude + dv * adj_rv
    adj_d = adj_direction / clamped
    adj_length = stiffness * adj_magnitude
    if length > 1.0e-9:
        adj_length = adj_length - wp.dot(adj_direction, d) / (clamped * clamped)
    if length > 0.0:
        adj_d = adj_d + d * (adj_length / length)
    return adj_d, direction * adj_rv, -stiffness * adj_magnitude


@wp.func
def muscle_natural_next_adjoint(
    command: float, min_ratio: float, max_ratio: float, rest: float, time_constant: float, dt: float, adj_next: float
):
    """Reverse pass of :func:`~crawlies.kernels.step.muscle_natural_next`: d L / d (natural, command)."""
    gain = dt / (time_constant + dt)
    slope = float(0.0)  # d target ratio / d command, zero where the clamp holds it
    if command >= -1.0 and command <= 1.0:
        if command >= 0.0:
            slope = max_ratio - 1.0
        else:
            slope = 1.0 - min_ratio
    return adj_next * (1.0 - gain), adj_next * gain * slope * rest


@wp.kernel(enable_backward=False)
def springs_adjoint_kernel(
    # model
    spring_a: wp.array(dtype=wp.int32),
    spring_b: wp.array(dtype=wp.int32),
    spring_channel: wp.array(dtype=wp.int32),
    spring_rest_length: wp.array(dtype=wp.float32),
    spring_stiffness: wp.array(dtype=wp.float32),
    spring_damping: wp.array(dtype=wp.float32),
    spring_min_ratio: wp.array(dtype=wp.float32),
    spring_max_ratio: wp.array(dtype=wp.float32),
    spring_time_constant: wp.array(dtype=wp.float32),
    spring_max_force: wp.array(dtype=wp.float32),
    world_channel_start: wp.array(dtype=wp.int32),
    spring_world: wp.array(dtype=wp.int32),
    dt: float,
    # state in (the forward's)
    q: wp.array2d(dtype=wp.vec3),
    qd: wp.array2d(dtype=wp.vec3),
    command: wp.array2d(dtype=wp.float32),
    natural: wp.array2d(dtype=wp.float32),
    row: int,
    # adjoints in
    adj_force: wp.array2d(dtype=wp.vec3),
    adj_power: wp.array2d(dtype=wp.float32),
    # adjoints in (row + 1) and out (row)
    adj_natural: wp.array2d(dtype=wp.float32),
    # adjoints out
    adj_q: wp.array2d(dtype=wp.vec3),
    adj_qd: wp.array2d(dtype=wp.vec3),
    adj_command: wp.array2d(dtype=wp.float32),
):
    """Adjoint of one step of :func:`~crawlies.kernels.gradient.step_kernels.springs_kernel`, one thread per spring.

    One function on purpose: it replays ``springs_kernel``'s forward (the muscle's next natural length, the
    force and, for a muscle, its power), then walks those statements back in reverse order (power, force,
    its scatter onto the two nodes, natural length), so it reads against the forward kernel line by line. The
    force law's and the activation lag's reverse passes are already functions (:func:`spring_force_adjoint`,
    :func:`muscle_natural_next_adjoint`); what is left is the glue between them.
    """
    i = wp.tid()
    a = spring_a[i]
    b = spring_b[i]
    ch = spring_channel[i]
    w = spring_world[i]
    length = natural[row, i]
    u = float(0.0)
    g = int(0)
    if ch >= 0:
        g = world_channel_start[w] + ch
        u = command[row, g]
        length = muscle_natural_next(
            length, u, spring_rest_length[i], spring_min_ratio[i], spring_max_ratio[i], spring_time_constant[i], dt
        )
    xa = q[row, a]
    xb = q[row, b]
    va = qd[row, a]
    vb = qd[row, b]
    k = spring_stiffness[i]
    c = spring_damping[i]
    cap = spring_max_force[i]
    adj_f = adj_force[row, a] - adj_force[row, b]
    adj_rv = float(0.0)
    if ch >= 0:
        # power = |(|f| · rel_v)|, recomputed as the forward did
        d = xb - xa
        dist = wp.length(d)
        direction = d / wp.max(dist, 1.0e-9)
        rel_v = wp.dot(vb - va, direction)
        f = direction * saturate(k * (dist - length) + c * rel_v, cap)
        f_norm = wp.length(f)
        adj_p = adj_power[row, w]
        if f_norm * rel_v < 0.0:
            adj_p = -adj_p
        adj_rv = adj_p * f_norm
        if f_norm > 0.0:
            adj_f = adj_f + f * (adj_p * rel_v / f_norm)
    adj_d, adj_dv, adj_len = spring_force_adjoint(xa, xb, va, vb, length, k, c, cap, adj_f, adj_rv)
    wp.atomic_sub(adj_q, row, a, adj_d)
    wp.atomic_add(adj_q, row, b, adj_d)
    wp.atomic_sub(adj_qd, row, a, adj_dv)
    wp.atomic_add(adj_qd, row, b, adj_dv)
    adj_len = adj_len + adj_natural[row + 1, i]
    if ch >= 0:
        adj_prev, adj_u = muscle_natural_next_adjoint(
            u, spring_min_ratio[i], spring_max_ratio[i], spring_rest_length[i], spring_time_constant[i], dt, adj_len
        )
        adj_natural[row, i] = adj_natural[row, i] + adj_prev
        wp.atomic_add(adj_command, row, g, adj_u)
    else:
        adj_natural[row, i] = adj_natural[row, i] + adj_len


@wp.kernel(enable_backward=False)
def cpg_commands_adjoint_kernel(
    # control
    frequency: wp.array(dtype=wp.float32),
    amplitude: wp.array(dtype=wp.float32),
    phase: wp.array(dtype=wp.float32),
    offset: wp.array(dtype=wp.float32),
    dt: float,
    control_every: int,
    start: int,
    rows: int,
    # adjoints in
    adj_command: wp.array2d(dtype=wp.float32),
    # adjoints out
    adj_frequency: wp.array(dtype=wp.float32),
    adj_amplitude: wp.array(dtype=wp.float32),
    adj_phase: wp.array(dtype=wp.float32),
    adj_offset: wp.array(dtype=wp.float32),
):
    """Adjoint of a segment of CPG commands u = clamp(offset + amplitude · sin(2π f t + phase), −1, 1).

    One thread per channel sums over the segment's ``rows`` rows, so each parameter gets one add.
    """
    g = wp.tid()
    f = frequency[g]
    amp = amplitude[g]
    ph = phase[g]
    off = offset[g]
    d_f = float(0.0)
    d_amp = float(0.0)
    d_ph = float(0.0)
    d_off = float(0.0)
    for row in range(rows):
        step = start + row
        t = float(step - step % control_every) * dt
        arg = TWO_PI * f * t + ph
        s = wp.sin(arg)
        u = off + amp * s
        if u >= -1.0 and u <= 1.0:
            adj = adj_command[row, g]
            d_off += adj
            d_amp += adj * s
            d_arg = adj * amp * wp.cos(arg)
            d_ph += d_arg
            d_f += d_arg * TWO_PI * t
    adj_frequency[g] = adj_frequency[g] + d_f
    adj_amplitude[g] = adj_amplitude[g] + d_amp
    adj_phase[g] = adj_phase[g] + d_ph
    adj_offset[g] = adj_offset[g] + d_off


@wp.func
def flat_contact_force_adjoint(
    p: SimParams, q: wp.vec3, qd: wp.vec3, mass: float, radius: float, mu: float, adj_force: wp.vec3
):
    """Reverse pass of :func:`~crawlies.kernels.physics.contact_force` on flat ground (``terrain_kind`` 0).

    Given d L / d (contact force [1/N]), return d L / d (position [1/m], velocity [s/m]).
    """
    adj_q = wp.vec3(0.0)
    adj_qd = wp.vec3(0.0)
    depth = radius - q[1]
    if depth <= 0.0:
        return adj_q, adj_qd
    vn = qd[1]
    raw = mass * (p.ground_stiffness * depth - p.ground_damping * vn)
    fn = wp.max(raw, 0.0)
    vt = wp.vec3(qd[0], 0.0, qd[2])
    speed = wp.length(vt)
    adj_fn = adj_force[1]
    adj_vt = wp.vec3(0.0)
    if speed > 0.0:
        mu_eff = mu * p.ground_friction
        root = wp.sqrt(speed * speed + p.friction_velocity * p.friction_velocity)
        coulomb = mu_eff * fn * speed / root
        cap = mass * speed / p.dt
        ft_mag = wp.min(coulomb, cap)
        ratio = ft_mag / speed
        adj_vt = -adj_force * ratio
        adj_ratio = -wp.dot(adj_force, vt)
        adj_ft_mag = adj_ratio / speed
        adj_speed = -adj_ratio * ratio / speed
        if coulomb < cap:
            adj_fn = adj_fn + adj_ft_mag * mu_eff * speed / root
            adj_speed = adj_speed + adj_ft_mag * mu_eff * fn * p.friction_velocity * p.friction_velocity / (
                root * root * root
            )
        else:
            adj_speed = adj_speed + adj_ft_mag * mass / p.dt
        adj_vt = adj_vt + vt * (adj_speed / speed)
    adj_raw = float(0.0)
    if raw > 0.0:
        adj_raw = adj_fn
    adj_q = wp.vec3(0.0, -adj_raw * mass * p.ground_stiffness, 0.0)
    adj_qd = wp.vec3(adj_vt[0], -adj_raw * mass * p.ground_damping, adj_vt[2])
    return adj_q, adj_qd


@wp.kernel(enable_backward=False)
def integrate_adjoint_kernel(
    # model
    node_mass: wp.array(dtype=wp.float32),
    node_radius: wp.array(dtype=wp.float32),
    node_friction: wp.array(dtype=wp.float32),
    world_dims: wp.array(dtype=wp.int32),
    node_world: wp.array(dtype=wp.int32),
    p: SimParams,
    step: int,
    # state in (the forward's)
    force: wp.array2d(dtype=wp.vec3),
    q: wp.array2d(dtype=wp.vec3),
    qd: wp.array2d(dtype=wp.vec3),
    failed_step: wp.array(dtype=wp.int32),
    row: int,
    # adjoints in (row + 1) and out (row)
    adj_q: wp.array2d(dtype=wp.vec3),
    adj_qd: wp.array2d(dtype=wp.vec3),
    # adjoints in
    adj_com_sum: wp.array2d(dtype=wp.float32),
    # adjoints out
    adj_force: wp.array2d(dtype=wp.vec3),
):
    """Adjoint of one step of :func:`~crawlies.kernels.gradient.step_kernels.integrate_kernel` with the forward
    contact law on flat ground (no smoothing), one thread per node."""
    i = wp.tid()
    w = node_world[i]
    x = q[row, i]
    v = qd[row, i]
    adj_x_new = adj_q[row + 1, i]
    adj_v_new = adj_qd[row + 1, i]
    if failed_step[w] < step:  # frozen: row + 1 is a copy of row
        adj_q[row, i] = adj_q[row, i] + adj_x_new
        adj_qd[row, i] = adj_qd[row, i] + adj_v_new
        return
    mass = node_mass[i]
    radius = node_radius[i]
    mu = node_friction[i]
    dims = world_dims[w]
    x_new, v_new = integrate_node(p, x, v, force[row, i], mass, radius, mu, dims)
    if node_in_bounds(p, x_new, v_new):
        adj_x = adj_x_new + wp.vec3(0.0, mass * adj_com_sum[row + 1, w], 0.0)
        adj_v = adj_v_new + adj_x * p.dt  # through x_new = v_new dt + x
        if dims == 2:
            adj_v = wp.vec3(adj_v[0], adj_v[1], 0.0)
        adj_f = adj_v * (p.dt / mass)  # through v_new = v + f dt / m
        adj_force[row, i] = adj_force[row, i] + adj_f
        adj_v = adj_v - adj_f * (p.air_damping * mass)
        contact_q, contact_qd = flat_contact_force_adjoint(p, x, v, mass, radius, mu, adj_f)
        adj_q[row, i] = adj_q[row, i] + adj_x + contact_q
        adj_qd[row, i] = adj_qd[row, i] + adj_v + contact_qd
    else:  # this step failed the world: row + 1 is a copy of row
        adj_q[row, i] = adj_q[row, i] + adj_x_new
        adj_qd[row, i] = adj_qd[row, i] + adj_v_new


# -- op-code commands with smooth slot boundaries --------------------------------------------------------
@wp.func
def smooth_ramp_adjoint(x: float, half_width: float):
    """(value, d/dx, d/d half_width) of :func:`~crawlies.kernels.gradient.step_kernels.smooth_ramp`."""
    s = wp.clamp((x + half_width) / (2.0 * half_width), 0.0, 1.0)
    d_s = 6.0 * s * (1.0 - s)  # 0 where the clamp is active
    return s * s * (3.0 - 2.0 * s), d_s / (2.0 * half_width), -d_s * x / (2.0 * half_width * half_width)


@wp.func
def slot_duration_adjoint(
    k0: int, n: int, j: int, w: int, adj: float, adj_slot_start: wp.array(dtype=wp.float32),
    adj_period: wp.array(dtype=wp.float32),
):
    """Scatter d L / d (duration of slot j) onto the slot starts and the period it is the difference of."""
    if adj != 0.0:
        if j + 1 < n:
            wp.atomic_add(adj_slot_start, k0 + j + 1, adj)
        else:
            wp.atomic_add(adj_period, w, adj)
        wp.atomic_add(adj_slot_start, k0 + j, -adj)


@wp.func
def table_entry(first: wp.array(dtype=wp.float32), steady: wp.array(dtype=wp.float32), i: int, later: bool):
    """Entry i of the first-loop or the later-loop command table."""
    if later:
        return steady[i]
    return first[i]


@wp.func
def add_table_entry(adj_first: wp.array(dtype=wp.float32), adj_steady: wp.array(dtype=wp.float32), i: int,
                    later: bool, value: float):
    """Add ``value`` to entry i of the first-loop or later-loop table adjoint (the thread owns the entry)."""
    if later:
        adj_steady[i] = adj_steady[i] + value
    else:
        adj_first[i] = adj_first[i] + value


@wp.kernel(enable_backward=False)
def opcode_commands_adjoint_kernel(
    # model
    channel_world: wp.array(dtype=wp.int32),
    world_channel_start: wp.array(dtype=wp.int32),
    # control
    op_world_start: wp.array(dtype=wp.int32),
    op_period: wp.array(dtype=wp.float32),
    op_slot_start: wp.array(dtype=wp.float32),
    op_table_start: wp.array(dtype=wp.int32),
    op_first: wp.array(dtype=wp.float32),
    op_steady: wp.array(dtype=wp.float32),
    tau: float,
    dt: float,
    control_every: int,
    start: int,
    rows: int,
    # adjoints in
    adj_command: wp.array2d(dtype=wp.float32),
    # adjoints out
    adj_first: wp.array(dtype=wp.float32),
    adj_steady: wp.array(dtype=wp.float32),
    adj_slot_start: wp.array(dtype=wp.float32),
    adj_period: wp.array(dtype=wp.float32),
):
    """Adjoint of a segment of :func:`~crawlies.kernels.gradient.step_kernels.smooth_opcode_command` (``tau > 0``).

    One thread per channel walks the segment's rows. A channel's table entries are its own, so they take
    plain adds; the slot starts and the period are shared by a world's channels and get atomic adds, which
    happen only inside the boundary ramps (elsewhere the command is the table value and depends on nothing
    else). ``min`` and ``clamp`` follow Warp's conventions (``min`` ties go to the second argument; ``clamp``
    passes the gradient for low <= x < high), so this equals the generated adjoint.

    One function on purpose: each row replays ``smooth_opcode_command``'s forward (slot, neighbours, ramps,
    u), then walks it back in reverse order (clamp, table entries, ramps, the ``min``s of the half-widths,
    durations onto slot starts and period), so it reads against that function line by line; the pieces
    with a closed form are already functions (:func:`smooth_ramp_adjoint`, :func:`slot_duration_adjoint`).
    """
    g = wp.tid()
    w = channel_world[g]
    k0 = op_world_start[w]
    n = op_world_start[w + 1] - k0
    period = op_period[w]
    chan0 = world_channel_start[w]
    width = world_channel_start[w + 1] - chan0
    base = op_table_start[w] + (g - chan0)
    for row in range(rows):
        adj = adj_command[row, g]
        if adj == 0.0:
            continue
        step = start + row
        t = float(step - step % control_every) * dt
        loop, phase = loop_phase(period, t)
        slot = slot_at(op_slot_start, k0, n, phase)
        later = loop >= 1.0
        # The table entries of the slot and its neighbours (the previous one in the same loop's table),
        # and the durations around it.
        j_prev, j_next, next_later, d_prev, d_cur, d_next = slot_neighbours(op_slot_start, k0, n, period, slot,
                                                                             later)
        i_cur = base + slot * width
        i_next = base + j_next * width
        cur = table_entry(op_first, op_steady, i_cur, later)
        nxt = table_entry(op_first, op_steady, i_next, next_later)
        prev = float(0.0)
        i_prev = int(-1)
        if j_prev >= 0:
            i_prev = base + j_prev * width
            prev = table_entry(op_first, op_steady, i_prev, later)
        s0 = op_slot_start[k0 + slot]
        m0 = wp.min(d_prev, d_cur)
        h_start = wp.min(tau, 0.5 * m0)
        m1 = wp.min(d_cur, d_next)
        h_end = wp.min(tau, 0.5 * m1)
        x0 = phase - s0
        x1 = phase - (s0 + d_cur)
        r0, r0_x, r0_h = smooth_ramp_adjoint(x0, h_start)
        r1, r1_x, r1_h = smooth_ramp_adjoint(x1, h_end)
        u = cur + (cur - prev) * (r0 - 1.0)
        u = u + (nxt - cur) * r1
        if u < -1.0 or u >= 1.0:  # Warp's clamp: fmin(fmax(-1, u), 1) passes the gradient for -1 <= u < 1
            continue
        # u = cur + (cur - prev)(r0 - 1) + (nxt - cur) r1
        add_table_entry(adj_first, adj_steady, i_cur, later, adj * (r0 - r1))
        if i_prev >= 0:
            add_table_entry(adj_first, adj_steady, i_prev, later, adj * (1.0 - r0))
        add_table_entry(adj_first, adj_steady, i_next, next_later, adj * r1)
        a_r0 = adj * (cur - prev)
        a_r1 = adj * (nxt - cur)
        a_x0 = a_r0 * r0_x
        a_x1 = a_r1 * r1_x
        a_h0 = a_r0 * r0_h
        a_h1 = a_r1 * r1_h
        if a_x0 == 0.0 and a_x1 == 0.0 and a_h0 == 0.0 and a_h1 == 0.0:
            continue  # away from the ramps: nothing else moves the command
        a_phase = a_x0 + a_x1
        a_s0 = -a_phase
        a_dcur = -a_x1
        a_dprev = float(0.0)
        a_dnext = float(0.0)
        if not (tau < 0.5 * m1):  # wp.min(tau, b): the gradient goes to b unless tau < b
            if d_cur < d_next:
                a_dcur += 0.5 * a_h1
            else:
                a_dnext += 0.5 * a_h1
        if not (tau < 0.5 * m0):
            if d_prev < d_cur:
                a_dprev += 0.5 * a_h0
            else:
                a_dcur += 0.5 * a_h0
        if i_prev < 0:  # d_prev is d_cur itself
            a_dcur += a_dprev
            a_dprev = 0.0
        wp.atomic_add(adj_slot_start, k0 + slot, a_s0)
        wp.atomic_add(adj_period, w, -loop * a_phase)  # phase = t - floor(t / period) period
        slot_duration_adjoint(k0, n, slot, w, a_dcur, adj_slot_start, adj_period)
        slot_duration_adjoint(k0, n, j_prev, w, a_dprev, adj_slot_start, adj_period)
        slot_duration_adjoint(k0, n, j_next, w, a_dnext, adj_slot_start, adj_period)
