"""Physics against independent truth: analytic solutions, conservation, and a NumPy reference."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from crawlies.creatures import CreatureBuilder
from crawlies.kernels.options import SimOptions, Terrain
from crawlies.kernels.reference import ReferenceSim
from crawlies.kernels.simulate import simulate

FREE = SimOptions(gravity=0.0, max_distance=1e4)


def _single(y: float = 10.0, *, radius: float = 0.05, friction: float = 0.8, dims: int = 3):
    b = CreatureBuilder(dims, "point")
    b.node((0.0, y, 0.0), mass=0.7, radius=radius, friction=friction)
    return b.build()


def test_free_fall_matches_discrete_and_continuous_solutions(device):
    """A falling node follows the symplectic-Euler closed form exactly and ½gt² to O(dt)."""
    opts = SimOptions()
    traj = simulate(_single(), seconds=1.0, device=device, options=opts, record_every=10)[0]
    n = np.arange(traj.frame_count) * 10
    discrete = 10.0 - opts.gravity * opts.dt**2 * n * (n + 1) / 2
    np.testing.assert_allclose(traj.positions[:, 0, 1], discrete, rtol=0, atol=2e-5)
    continuous = 10.0 - 0.5 * opts.gravity * traj.times**2
    np.testing.assert_allclose(traj.positions[:, 0, 1], continuous, atol=opts.gravity * opts.dt * 1.0 + 1e-5)


def test_two_node_spring_period_within_one_percent(device):
    """A free-floating stretched spring oscillates with period 2π√(μ/k) (< 1 % error at dt = 1 ms)."""
    b = CreatureBuilder(3, "dumbbell")
    i = b.node((0.0, 1.0, 0.0), mass=1.0)
    j = b.node((0.5, 1.0, 0.0), mass=0.5)
    k = 400.0
    b.muscle(i, j, stiffness=k, damping=0.0, rest_length=0.4)
    traj = simulate(b.build(), seconds=3.0, device=device, options=FREE)[0]
    length = np.linalg.norm(traj.positions[:, 1] - traj.positions[:, 0], axis=1) - 0.4
    crossings = traj.times[1:][(length[:-1] > 0) & (length[1:] <= 0)]
    measured = np.diff(crossings).mean()
    expected = 2 * math.pi * math.sqrt((1.0 * 0.5 / 1.5) / k)
    assert abs(measured - expected) / expected < 0.01


def test_sliding_stopping_distance_within_three_percent(device):
    """A node sliding on flat ground stops after v²/(2μg)."""
    mu, v0 = 0.5, 2.0
    spec = _single(0.05, friction=mu)
    traj = simulate(spec, seconds=1.5, device=device, initial_velocities=np.array([[v0, 0.0, 0.0]]))[0]
    distance = traj.positions[-1, 0, 0] - traj.positions[0, 0, 0]
    expected = v0**2 / (2 * mu * 9.81)
    assert abs(distance - expected) / expected < 0.03
    assert abs(traj.positions[-1, 0, 0] - traj.positions[-100, 0, 0]) < 1e-4


def _wobbly(dims: int):
    b = CreatureBuilder(dims, "wobbly")
    z = 0.0 if dims == 2 else 0.1
    p = [b.node((0.0, 1.0, 0.0)), b.node((0.3, 1.1, z), mass=0.5), b.node((0.5, 1.4, 0.0)), b.node((0.1, 1.5, -z))]
    b.bone(p[0], p[1])
    b.muscle(p[1], p[2], stiffness=300.0, damping=0.0, rest_length=0.25)
    b.muscle(p[2], p[3], stiffness=500.0, damping=0.0)
    b.bone(p[3], p[0], damping=0.0)
    b.angular_spring(p[0], p[1], p[2], stiffness=2.0, damping=0.0)
    return b.build()


def _spring_body(dims: int, *, damping: float = 0.0):
    """Four nodes 1 m above the ground, three bones, two muscles (one pre-stretched) and an angular spring: soft
    enough (ω_max h ≈ 0.05) that the step's energy error is small, stiff enough to ring through 3 s."""
    b = CreatureBuilder(dims, "springs")
    z = 0.0 if dims == 2 else 0.1
    p = [b.node((0.0, 1.0, 0.0)), b.node((0.3, 1.1, z), mass=0.5), b.node((0.5, 1.4, 0.0)),
         b.node((0.1, 1.5, -z), mass=0.8)]
    b.bone(p[0], p[1], stiffness=800.0, damping=damping)
    b.muscle(p[1], p[2], stiffness=300.0, damping=damping, rest_length=0.25)
    b.muscle(p[2], p[3], stiffness=500.0, damping=damping)
    b.bone(p[3], p[0], stiffness=600.0, damping=damping)
    b.bone(p[0], p[2], stiffness=400.0, damping=damping)
    b.angular_spring(p[0], p[1], p[2], stiffness=2.0, damping=0.0)
    return b.build()


def _potential(spec, q):
    """Elastic energy [J] of springs and angular springs at positions q (..., node_count, 3), in float64."""
    from crawlies.creatures.builder import rest_angle

    energy = np.zeros(q.shape[:-2])
    for s in (*spec.bones, *spec.muscles):
        length = np.linalg.norm(q[..., s.b, :] - q[..., s.a, :], axis=-1)
        energy = energy + 0.5 * s.stiffness * (length - s.rest_length) ** 2
    for s in spec.angular_springs:
        angle = np.vectorize(lambda *abc: rest_angle(*abc, spec.dims), signature="(3),(3),(3)->()")(
            q[..., s.a, :], q[..., s.b, :], q[..., s.c, :])
        energy = energy + 0.5 * s.stiffness * (angle - s.target) ** 2
    return energy


def _energy_and_dissipation(spec, q, dt, air_damping=0.0):
    """Mechanical energy [J] and the power its dampers dissipate [W] at frames 1 … F−2 of a trajectory recorded
    every step, q (F, node_count, 3). Semi-implicit Euler is leapfrog with the velocity it stores half a step
    behind the positions, so the velocity in step with q_n is the central difference (q_{n+1} − q_{n−1}) / 2h;
    the energy built from it errs by O(h²) and does not drift. Dissipation: Σ c (dl/dt)² over damped springs
    plus air_damping · Σ m |v|², every rate a central difference of the positions."""
    m = np.array([n.mass for n in spec.nodes])
    v = (q[2:] - q[:-2]) / (2 * dt)
    kinetic = 0.5 * (m[:, None] * v**2).sum((-1, -2))
    power = air_damping * (m[:, None] * v**2).sum((-1, -2))
    for s in (*spec.bones, *spec.muscles):
        length = np.linalg.norm(q[:, s.b] - q[:, s.a], axis=-1)
        power = power + s.damping * ((length[2:] - length[:-2]) / (2 * dt)) ** 2
    return kinetic + _potential(spec, q[1:-1]), power


def _step_energy_error(spec, v0, dt) -> float:
    """Leapfrog's bound on the energy error, relative to the energy, of a body starting at rest with velocities
    v0: a harmonic mode of angular frequency ω conserves ½v² + ½ω²x²(1 − (ωh)²/4), so its energy H strays
    from that invariant by at most (ωh)²/4 · H; weighting each mode of the linearised body (stiffness: the
    Hessian of :func:`_potential` at rest, by central differences) by its share of the initial kinetic
    energy gives the whole body's bound."""
    d = spec.dims
    rest = np.array([n.position for n in spec.nodes], dtype=float)
    m = np.repeat([n.mass for n in spec.nodes], d)
    n, eps = rest.shape[0] * d, 1e-5
    hessian = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            def at(si, sj, i=i, j=j):
                q = rest.copy()
                q[i // d, i % d] += si * eps
                q[j // d, j % d] += sj * eps
                return _potential(spec, q)
            hessian[i, j] = (at(1, 1) - at(1, -1) - at(-1, 1) + at(-1, -1)) / (4 * eps * eps)
    omega2, modes = np.linalg.eigh(hessian / np.sqrt(m[:, None] * m[None, :]))
    share = (modes.T @ (np.sqrt(m) * v0[:, :d].ravel())) ** 2
    return float((np.clip(omega2, 0.0, None) * dt * dt / 4 * share).sum() / share.sum())


def _kick(spec, rng, speed=1.0):
    """Random node velocities [m/s] with no net momentum (the body stays where it is)."""
    v0 = rng.normal(0.0, speed, (spec.node_count, 3))
    if spec.dims == 2:
        v0[:, 2] = 0.0
    m = np.array([n.mass for n in spec.nodes])
    return v0 - (m[:, None] * v0).sum(0) / m.sum()


@pytest.mark.parametrize("dims", [2, 3])
def test_undamped_springs_conserve_energy_momentum_and_angular_momentum(device, dims):
    """A free-flying undamped spring body (no gravity, no ground contact, no drag) keeps its energy within
    leapfrog's (ωh)²/4 bound for 3 s, and its momentum and angular momentum to float32 rounding."""
    spec = _spring_body(dims)
    v0 = _kick(spec, np.random.default_rng(1))
    traj = simulate(spec, seconds=3.0, device=device, options=FREE, initial_velocities=v0, record_every=1)[0]
    q = traj.positions.astype(np.float64)
    assert not traj.failed and q[:, :, 1].min() > 0.5  # never near the ground
    energy, _ = _energy_and_dissipation(spec, q, FREE.dt)
    bound = _step_energy_error(spec, v0, FREE.dt)
    assert 1e-5 < bound < 1e-3  # soft springs: a bound tight enough to see a 1 % force-law error
    np.testing.assert_allclose(energy, energy[0], rtol=bound, atol=0)
    assert np.ptp(_potential(spec, q)) > 0.3 * energy[0]  # energy really moved between kinetic and elastic
    # Symplectic Euler conserves Σ m v_n and Σ m q_n × v_n exactly (v_n = (q_n − q_{n−1}) / h, the velocity
    # that moved q_{n−1} to q_n), for forces that are equal, opposite and torque-free; float32 positions round
    # each velocity by about eps(|q|) / h.
    m = np.array([n.mass for n in spec.nodes])[:, None]
    v = np.diff(q, axis=0) / FREE.dt
    rounding = 4 * m.sum() * np.spacing(np.float32(np.abs(q).max())) / FREE.dt
    np.testing.assert_allclose((m * v).sum(1), np.zeros((len(v), 3)), atol=rounding)
    angular = (m * np.cross(q[1:], v)).sum(1)
    assert np.abs(angular[0]).max() > 0.01  # it spins
    np.testing.assert_allclose(angular, np.broadcast_to(angular[0], angular.shape), atol=rounding * np.abs(q).max())


@pytest.mark.parametrize("dims", [2, 3])
def test_damped_energy_loss_equals_the_damping_work(device, dims):
    """With spring damping and air drag, the energy lost by each frame equals the work of the dampers up to
    then, computed independently from the positions (Σ c (dl/dt)² + drag · Σ m v²)."""
    spec = _spring_body(dims, damping=0.5)
    air = 0.2
    opts = replace(FREE, air_damping=air)
    v0 = _kick(spec, np.random.default_rng(1))
    traj = simulate(spec, seconds=3.0, device=device, options=opts, initial_velocities=v0, record_every=1)[0]
    q = traj.positions.astype(np.float64)
    energy, power = _energy_and_dissipation(spec, q, opts.dt, air)
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * opts.dt)])  # trapezoid rule
    assert energy[-1] < 0.5 * energy[0]  # the dampers took most of it
    # Tolerance: the undamped step's bound, plus the dampers' lag: they act on the velocity half a step behind
    # the positions, v − (h/2) a, which adds (h/4) c (dl/dt)² |₀ᵗ to the work, at most (h/2) (c/μ) of the energy
    # per spring (μ: its reduced mass), (h/2) · drag for the air.
    masses = np.array([n.mass for n in spec.nodes])
    rates = sum(s.damping * (1 / masses[s.a] + 1 / masses[s.b]) for s in (*spec.bones, *spec.muscles)) + air
    tolerance = (_step_energy_error(spec, v0, opts.dt) + opts.dt / 2 * rates) * energy[0]
    assert tolerance < 0.01 * (energy[0] - energy[-1])  # 1 % more damping would show
    np.testing.assert_allclose(energy[0] - energy, work, rtol=0, atol=tolerance)


@pytest.mark.parametrize("dims", [2, 3])
def test_a_frictionless_bounce_conserves_energy_and_ground_damping_takes_it(device, dims):
    """Thrown at an undamped, frictionless ground (no gravity), a spring body bounces with its energy plus the
    contact's penalty energy ½ m k_g depth² within (ω_g h)²/4 (ω_g = √k_g, the contact's own frequency); with
    the default ground damping the same throw loses over a third and never gains."""
    spec = _spring_body(dims)
    v0 = _kick(spec, np.random.default_rng(1), speed=0.3) - np.array([0.0, 1.5, 0.0])
    m = np.array([n.mass for n in spec.nodes])
    radius = np.array([n.radius for n in spec.nodes])
    totals = {}
    for damping in (0.0, 150.0):
        opts = replace(FREE, ground_damping=damping, ground_friction=0.0)
        traj = simulate(spec, seconds=2.0, device=device, options=opts, initial_velocities=v0, record_every=1)[0]
        q = traj.positions.astype(np.float64)
        depth = np.clip(radius - q[1:-1, :, 1], 0.0, None)
        assert (depth > 0).any(axis=1).sum() > 20 and q[-1, :, 1].min() > 0.2  # it hit the ground and left it
        energy, _ = _energy_and_dissipation(spec, q, opts.dt)
        totals[damping] = energy + 0.5 * opts.ground_stiffness * (m * depth**2).sum(1)
    bound = opts.ground_stiffness * opts.dt**2 / 4
    np.testing.assert_allclose(totals[0.0], totals[0.0][0], rtol=bound, atol=0)
    damped = totals[150.0]
    assert damped[-1] < 0.67 * damped[0]
    assert np.diff(damped).max() < bound * damped[0]


@pytest.mark.parametrize("dims", [2, 3])
def test_angular_spring_returns_to_target(device, dims):
    """A bent joint relaxes to its angular spring's target angle."""
    from crawlies.creatures.builder import rest_angle

    b = CreatureBuilder(dims, "elbow")
    i = b.node((0.0, 1.0, 0.0), mass=0.2)
    j = b.node((0.3, 1.0, 0.0), mass=0.2)
    k = b.node((0.3, 1.3, 0.0), mass=0.2)
    b.bone(i, j)
    b.bone(j, k)
    target = 2.2 if dims == 3 else 4.0
    b.angular_spring(i, j, k, target=target, stiffness=3.0)
    traj = simulate(b.build(), seconds=3.0, device=device, options=FREE, record_every=100)[0]
    q = traj.positions[-1]
    assert rest_angle(q[0], q[1], q[2], dims) == pytest.approx(target, abs=1e-3)


def test_warp_step_matches_numpy_reference(device):
    """200 actuated steps with contact agree with the independent NumPy reference to float32 tolerance."""
    spec = _wobbly(3)
    spec_ground = _lowered(spec)
    rng = np.random.default_rng(3)
    steps = 200
    # Commands held for 50 steps each: per-step random flips make float32 and float64 part ways at contact
    # switches, which says nothing about the step's correctness.
    commands = np.repeat(rng.uniform(-1, 1, (4, spec_ground.actuator_count)), 50, axis=0)
    opts = SimOptions()
    traj = simulate(spec_ground, controls=commands, seconds=steps * opts.dt, device=device, options=opts)[0]
    ref = ReferenceSim(spec_ground, 1, opts)
    st = ref.initial_state()
    for k in range(steps):
        st = ref.step(st, commands[k][None])
        np.testing.assert_allclose(traj.positions[k + 1], st.q[0], atol=5e-6, err_msg=f"step {k}")


def _lowered(spec):
    """The same creature with its lowest node touching the ground (so the reference exercises contact)."""
    drop = min(n.position[1] - n.radius for n in spec.nodes) + 0.002
    nodes = tuple(replace(n, position=(n.position[0], n.position[1] - drop, n.position[2])) for n in spec.nodes)
    return replace(spec, nodes=nodes)


def test_mixed_batch_equals_separate_runs(device):
    """Two morphologies simulated in one population give the trajectories each gives alone."""
    a, b = _lowered(_wobbly(3)), _lowered(_wobbly(2))
    rng = np.random.default_rng(4)
    ca, cb = rng.uniform(-1, 1, (50, a.channel_count)), rng.uniform(-1, 1, (50, b.channel_count))
    together = simulate([a, b, a], controls=[ca, cb, ca], seconds=0.5, device=device)
    alone_a = simulate(a, controls=ca, seconds=0.5, device=device)[0]
    alone_b = simulate(b, controls=cb, seconds=0.5, device=device)[0]
    np.testing.assert_array_equal(together[0].positions, alone_a.positions)
    np.testing.assert_array_equal(together[2].positions, alone_a.positions)
    np.testing.assert_array_equal(together[1].positions, alone_b.positions)


def test_steps_for_counts_whole_steps_and_refuses_durations_the_kernels_cannot_run():
    """A duration becomes the nearest whole number of steps; one that would simulate nothing, or needs more
    steps than the kernels' 32-bit step counter holds, is refused with the numbers, not wrapped round."""
    from crawlies.kernels.options import MAX_STEPS

    opts = SimOptions()
    assert opts.steps_for(10.0) == 10_000 and opts.steps_for(0.0) == 0 and opts.steps_for(0.0006) == 1
    assert opts.steps_for(MAX_STEPS * opts.dt) == MAX_STEPS
    with pytest.raises(ValueError, match="expected at most 2,147,483,647 steps"):
        opts.steps_for((MAX_STEPS + 1) * opts.dt)
    with pytest.raises(ValueError, match="less than half a step"):
        opts.steps_for(0.0004)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="finite duration"):
            opts.steps_for(bad)
    # a duration between half a step and one and a half simulates exactly one step: frame 0 and one more
    traj = simulate(_single(), seconds=0.0012, device="cpu", record_every=1)[0]
    assert traj.frame_count == 2


def test_same_inputs_bit_identical_on_cpu():
    """Two identical CPU rollouts are bit-for-bit equal."""
    spec = _lowered(_wobbly(3))
    c = np.random.default_rng(5).uniform(-1, 1, (100, spec.channel_count))
    t1 = simulate(spec, controls=c, seconds=1.0, device="cpu")[0]
    t2 = simulate(spec, controls=c, seconds=1.0, device="cpu")[0]
    np.testing.assert_array_equal(t1.positions, t2.positions)


def test_fused_and_per_step_paths_agree(device):
    """The fused rollout kernel and the one-launch-per-step reference produce the same trajectory."""
    spec = _lowered(_wobbly(3))
    c = np.random.default_rng(6).uniform(-1, 1, (30, spec.channel_count))
    fused = simulate(spec, controls=c, seconds=0.3, device=device, record_every=7)[0]
    stepped = simulate(spec, controls=c, seconds=0.3, device=device, record_every=7, fused=False)[0]
    np.testing.assert_array_equal(fused.positions, stepped.positions)


def test_cpu_and_cuda_agree(cuda_device):
    """CPU and CUDA trajectories agree to float tolerance."""
    spec = _lowered(_wobbly(3))
    c = np.random.default_rng(7).uniform(-1, 1, (50, spec.channel_count))
    cpu = simulate(spec, controls=c, seconds=0.5, device="cpu")[0]
    gpu = simulate(spec, controls=c, seconds=0.5, device=cuda_device)[0]
    np.testing.assert_allclose(cpu.positions, gpu.positions, atol=1e-4)


def test_unstable_world_is_flagged_and_isolated(device):
    """A world that blows up is flagged and frozen; its neighbours are unaffected."""
    good = _lowered(_wobbly(3))
    b = CreatureBuilder(3, "unstable")
    i, j = b.node((0.0, 0.5, 0.0), mass=0.01), b.node((0.2, 0.5, 0.0), mass=0.01)
    b.bone(i, j, stiffness=1e7, rest_length=0.1)
    bad = b.build()
    trajs = simulate([good, bad], seconds=1.0, device=device, record_every=10)
    alone = simulate(good, seconds=1.0, device=device, record_every=10)[0]
    assert trajs[1].failed and trajs[1].failed_step >= 0
    assert np.all(np.isfinite(trajs[1].positions))
    assert not trajs[0].failed
    np.testing.assert_array_equal(trajs[0].positions, alone.positions)


def test_closed_claw_holds_load_and_slides_when_open(device):
    """On a frictionless slope a closed claw holds (slip < 1 mm/s); an open one slides down."""
    angle, radius, mass = 0.3, 0.03, 0.5
    terrain = Terrain(kind="slope", angle=angle)
    opts = SimOptions(terrain=terrain)
    b = CreatureBuilder(3, "gripper")
    x = 1.0
    b.node((x, math.tan(angle) * x + radius / math.cos(angle), 0.0), mass=mass, radius=radius, friction=0.0)
    b.claw(0, strength=3.0 * mass * 9.81)
    spec = b.build()
    closed = simulate(spec, controls=np.ones((1, 1)), seconds=3.0, device=device, options=opts)[0]
    late = closed.positions[-1001:, 0]
    slip_speed = np.linalg.norm(late[-1] - late[0]) / 1.0
    assert slip_speed < 1e-3
    assert closed.claw_grip[-1, 0] == 1.0
    opened = simulate(spec, controls=-np.ones((1, 1)), seconds=1.0, device=device, options=opts)[0]
    assert opened.positions[-1, 0, 0] < x - 0.5 * 9.81 * math.sin(angle) * math.cos(angle) * 0.8
    weak = CreatureBuilder(3, "weak")
    weak.node(spec.nodes[0].position, mass=mass, radius=radius, friction=0.0)
    weak.claw(0, strength=0.3 * mass * 9.81 * math.sin(angle))
    slipping = simulate(weak.build(), controls=np.ones((1, 1)), seconds=1.0, device=device, options=opts)[0]
    assert slipping.positions[-1, 0, 0] < x - 0.2


def test_a_recording_larger_than_free_memory_is_refused_before_it_is_allocated(monkeypatch, capsys, tmp_path):
    """simulate() checks a recording's size against the memory left before allocating it: a clear error
    (also as the CLI's one line) instead of an allocation failure or the OOM killer."""
    import crawlies.kernels.backends.contract as rollout_mod
    from crawlies.cli import main

    spec = _single()
    # 1,001 frames of one node: 12 B of position + 3 × 4 B of padded spring/channel/claw rows = 24 kB; ×4 copies
    monkeypatch.setattr(rollout_mod, "available_host_memory", lambda: 50_000)
    with pytest.raises(ValueError, match=r"recording: 1,001 frames of 1 world\(s\) need .* free memory"):
        simulate(spec, seconds=1.0, device="cpu", record_every=1)
    monkeypatch.setattr(rollout_mod, "available_host_memory", lambda: 200_000)
    assert simulate(spec, seconds=1.0, device="cpu", record_every=1)[0].frame_count == 1001
    monkeypatch.setattr(rollout_mod, "available_host_memory", lambda: 10**6)
    assert main(["simulate", "worm-2d", "--seconds", "100", "--out", str(tmp_path / "unused.npz")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "recording:" in err and "record fewer frames" in err
    assert not (tmp_path / "unused.npz").exists()
