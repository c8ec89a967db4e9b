"""The jump, climb and walk-efficient fitnesses equal their formulas (kernels/tasks.py, docs/physics.md#tasks)
computed independently in NumPy from the replayed trajectory, recorded every step: peak COM height gain;
final COM height gain plus a tenth of the forward progress capped at the step edge; distance per joule of
actuator work, the work re-integrated from the recorded positions and commands."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from conftest import arm_creature

from crawlies.creatures.format import load_creature
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.tasks import MIN_WORK, Task
from crawlies.optim.genomes import CpgConfig, CpgProgram, OpcodeProgram


def _programs(spec, count, seed):
    """Half op-code programs, half CPGs (one of them at rest: zero amplitudes and offsets)."""
    rng = np.random.default_rng(seed)
    dim = CpgConfig().dimension(spec.channel_count)
    cpgs = [CpgProgram.from_vector(rng.random(dim), spec.channel_count) for _ in range(count // 2 - 1)]
    idle = np.zeros(dim)
    idle[1 + 2 * spec.channel_count:] = 0.5  # offsets 0: every muscle at its rest length
    cpgs.append(CpgProgram.from_vector(idle, spec.channel_count))
    ops = [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(count - len(cpgs))]
    return cpgs + ops


def _replays(spec, task, programs, seconds):
    """The evaluator's scores of the programs (grouped by controller kind) and each one's replayed trajectory, one
    frame per step, in the same order."""
    ev = Evaluator(spec, task, seconds=seconds, device="cpu")
    kinds = [[p for p in programs if p.kind == kind] for kind in dict.fromkeys(p.kind for p in programs)]
    scores = [ev.evaluate(batch) for batch in kinds]  # one controller kind per batch
    score = SimpleNamespace(**{f: np.concatenate([getattr(s, f) for s in scores])
                               for f in ("fitness", "failed", "height_gain", "work")})
    trajs = [ev.replay(p, record_every=1)[0] for batch in kinds for p in batch]
    assert not score.failed.any() and not any(t.failed for t in trajs)
    assert all(t.frame_count == ev.steps + 1 for t in trajs)
    return ev, score, trajs


def _com(spec, positions):
    """Mass-weighted mean of positions (..., node_count, 3) [m], in float64."""
    m = np.array([n.mass for n in spec.nodes])
    return (positions.astype(np.float64) * m[:, None]).sum(-2) / m.sum()


def test_jump_fitness_is_the_peak_com_height_gain():
    """jump: max over every step of the COM height, minus the rest COM height."""
    spec = load_creature("jumper-2d")
    programs = _programs(spec, 8, seed=0)
    _, score, trajs = _replays(spec, Task("jump"), programs, seconds=1.5)
    com_y = np.array([_com(spec, t.positions)[:, 1] for t in trajs])
    expected = com_y.max(axis=1) - spec.rest_com[1]
    # float32: the kernel sums m·y over the nodes in single precision each step.
    np.testing.assert_allclose(score.fitness, expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(score.height_gain, expected, rtol=0, atol=1e-6)
    assert expected.max() > 0.02  # someone jumped
    assert (com_y.max(axis=1) - com_y[:, -1] > 0.01).any()  # a peak, not the final height


def test_climb_fitness_is_the_height_gained_on_the_step_plus_capped_progress():
    """climb: final COM height gain + 0.1 × forward COM progress clipped to ± the distance from the rest COM to
    the step's edge; the step is half the rest height, step_gap in front of the foremost node's surface."""
    spec = load_creature("quadruped-2d")
    task = Task("climb", step_gap=0.02)
    programs = _programs(spec, 12, seed=1)
    ev, score, trajs = _replays(spec, task, programs, seconds=3.0)
    rest = spec.rest_positions
    height = 0.5 * rest[:, 1].max()
    edge = rest[:, 0].max() + max(n.radius for n in spec.nodes) + task.step_gap
    terrain = ev.options.terrain
    assert (terrain.kind, terrain.height, terrain.position) == ("step", pytest.approx(height), pytest.approx(edge))
    final = np.array([_com(spec, t.positions[-1]) for t in trajs])
    distance = final[:, 0] - spec.rest_com[0]
    gap = edge - max(n.radius for n in spec.nodes) - spec.rest_com[0]
    expected = final[:, 1] - spec.rest_com[1] + 0.1 * np.clip(distance, -gap, gap)
    np.testing.assert_allclose(score.fitness, expected, rtol=0, atol=1e-9)
    assert (np.abs(distance) > gap).any() and (np.abs(distance) < gap).any()  # the cap both binds and does not


def _angle(u, v, dims):
    """Joint angle [rad] between arms u and v (..., 3): 2D signed in [0, 2π), 3D unsigned."""
    if dims == 2:
        return np.arctan2(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0], (u[..., :2] * v[..., :2]).sum(-1)) % (
            2 * np.pi)
    cos = (u * v).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.arccos(np.clip(cos, -1.0, 1.0))


def _actuator_work(spec, traj, dt):
    """Σ over steps of dt · (Σ_muscles |F · dl/dt| + Σ_actuated joints |τ · dθ/dt|) [J], re-integrated from the
    positions and commands recorded after every step. Step n acts on the state after step n − 1: positions
    q_n, velocities (q_n − q_{n−1}) / dt (zero at rest), and the command recorded after it; a muscle's natural
    length first lags toward its commanded length (backward Euler, time constant τ_m), then pulls with
    k (l − natural) + c dl/dt; a joint's target moves by command × range."""
    q = traj.positions.astype(np.float64)
    v = np.concatenate([np.zeros_like(q[:1]), np.diff(q, axis=0) / dt])[:-1]
    q, commands = q[:-1], traj.channel_command[1:].astype(np.float64)
    power = np.zeros(len(q))
    for i, s in enumerate(spec.muscles):
        d = q[:, s.b] - q[:, s.a]
        length = np.linalg.norm(d, axis=-1)
        rate = ((v[:, s.b] - v[:, s.a]) * d).sum(-1) / length
        u = np.clip(commands[:, i], -1.0, 1.0)
        target = s.rest_length * np.where(u >= 0, 1.0 + u * (s.max_ratio - 1.0), 1.0 + u * (1.0 - s.min_ratio))
        natural = np.empty(len(q))
        current = s.rest_length
        for n in range(len(q)):
            current += dt / (s.time_constant + dt) * (target[n] - current)
            natural[n] = current
        force = np.clip(s.stiffness * (length - natural) + s.damping * rate, -s.max_force, s.max_force)
        power += np.abs(force * rate)
    actuated = [s for s in spec.angular_springs if s.actuated]
    for i, s in enumerate(actuated):
        def theta(x, s=s):
            return _angle(x[:, s.a] - x[:, s.b], x[:, s.c] - x[:, s.b], spec.dims)

        eps = 1e-6  # dθ/dt as the directional derivative along the velocities (central difference)
        rate = (theta(q + eps * v) - theta(q - eps * v)) / (2 * eps)
        target = s.target + np.clip(commands[:, len(spec.muscles) + i], -1.0, 1.0) * s.range
        torque = np.clip(-s.stiffness * (theta(q) - target) - s.damping * rate, -s.max_torque, s.max_torque)
        power += np.abs(torque * rate)
    return dt * power.sum()


@pytest.mark.parametrize("name", ["quadruped-2d", "arm-2d", "arm-3d"])
def test_walk_efficient_fitness_is_distance_per_joule_of_actuator_work(name):
    """walk-efficient: COM progress along +x over max(work, MIN_WORK), the work re-integrated in NumPy (arm-*:
    actuated angular springs, which no built-in has)."""
    spec = arm_creature(int(name[-2]), height=0.052) if name.startswith("arm") else load_creature(name)
    assert name == "quadruped-2d" or any(s.actuated for s in spec.angular_springs)
    programs = _programs(spec, 10, seed=2)
    ev, score, trajs = _replays(spec, Task("walk-efficient"), programs, seconds=1.0)
    work = np.array([_actuator_work(spec, t, ev.options.dt) for t in trajs])
    # float32: velocities recovered from float32 positions err by about eps(|q|) / dt ≈ 1e-4 m/s a step (measured:
    # up to 4e-4 relative); an off-by-one command, a lagging natural length or a lost damping term is 1-20 %.
    np.testing.assert_allclose(score.work, work, rtol=1e-3, atol=1e-6)
    distance = np.array([_com(spec, t.positions[-1])[0] for t in trajs]) - spec.rest_com[0]
    expected = distance / np.maximum(work, MIN_WORK)
    np.testing.assert_allclose(score.fitness, expected, rtol=1e-3, atol=1e-9)
    # Both sides of the floor. The resting CPG's muscles count as working while the body settles: the work is
    # the muscles' whole spring force times their rate, passive or not.
    assert (work > MIN_WORK).any() and (work < MIN_WORK).any()
