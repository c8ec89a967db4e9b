"""Hand-written adjoints (kernels/gradient/adjoints.py) against central differences and Warp's generated adjoints."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from crawlies.creatures.library import builtin_creature
from crawlies.kernels.gradient.adjoints import (
    flat_contact_force_adjoint,
    muscle_natural_next_adjoint,
    spring_force_adjoint,
)
from crawlies.kernels.gradient.simulator import DiffSimulator, GradientSettings
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import SimParams, contact_force, sim_params, spring_force
from crawlies.kernels.step import muscle_natural_next
from crawlies.kernels.tasks import Task
from crawlies.optim.genomes import CpgConfig, CpgProgram

#: float32 central differences with h = 1e-3 on O(1) inputs: round-off ~1e-4 relative.
FD_RTOL = 1e-2
#: The same chain rule evaluated in another order (float32).
GENERATED_RTOL = 1e-5
#: Weights of the scalar L = w_f · force + w_v · rel_v whose gradient the spring tests take.
W_FORCE = wp.constant(wp.vec3(0.3, -0.7, 0.2))
W_REL_V = wp.constant(0.6)
W_NATURAL = wp.constant(0.8)


@wp.kernel
def _spring_loss(x: wp.array2d(dtype=wp.float32), loss: wp.array(dtype=wp.float32)):
    """Row i of x: qa, qb, va, vb (3 each), natural, stiffness, damping, max_force."""
    i = wp.tid()
    qa = wp.vec3(x[i, 0], x[i, 1], x[i, 2])
    qb = wp.vec3(x[i, 3], x[i, 4], x[i, 5])
    va = wp.vec3(x[i, 6], x[i, 7], x[i, 8])
    vb = wp.vec3(x[i, 9], x[i, 10], x[i, 11])
    f, rel_v = spring_force(qa, qb, va, vb, x[i, 12], x[i, 13], x[i, 14], x[i, 15])
    loss[i] = wp.dot(f, W_FORCE) + W_REL_V * rel_v


@wp.kernel(enable_backward=False)
def _spring_loss_adjoint(x: wp.array2d(dtype=wp.float32), grad: wp.array2d(dtype=wp.float32)):
    i = wp.tid()
    qa = wp.vec3(x[i, 0], x[i, 1], x[i, 2])
    qb = wp.vec3(x[i, 3], x[i, 4], x[i, 5])
    va = wp.vec3(x[i, 6], x[i, 7], x[i, 8])
    vb = wp.vec3(x[i, 9], x[i, 10], x[i, 11])
    adj_d, adj_dv, adj_natural = spring_force_adjoint(
        qa, qb, va, vb, x[i, 12], x[i, 13], x[i, 14], x[i, 15], W_FORCE, W_REL_V
    )
    for k in range(3):
        grad[i, k] = -adj_d[k]
        grad[i, 3 + k] = adj_d[k]
        grad[i, 6 + k] = -adj_dv[k]
        grad[i, 9 + k] = adj_dv[k]
    grad[i, 12] = adj_natural


@wp.kernel
def _muscle_loss(x: wp.array2d(dtype=wp.float32), loss: wp.array(dtype=wp.float32)):
    """Row i of x: natural, command, rest, min_ratio, max_ratio, time_constant, dt."""
    i = wp.tid()
    loss[i] = W_NATURAL * muscle_natural_next(x[i, 0], x[i, 1], x[i, 2], x[i, 3], x[i, 4], x[i, 5], x[i, 6])


@wp.kernel(enable_backward=False)
def _muscle_loss_adjoint(x: wp.array2d(dtype=wp.float32), grad: wp.array2d(dtype=wp.float32)):
    i = wp.tid()
    adj_natural, adj_command = muscle_natural_next_adjoint(
        x[i, 1], x[i, 3], x[i, 4], x[i, 2], x[i, 5], x[i, 6], W_NATURAL
    )
    grad[i, 0] = adj_natural
    grad[i, 1] = adj_command


@wp.kernel
def _contact_loss(x: wp.array2d(dtype=wp.float32), p: SimParams, loss: wp.array(dtype=wp.float32)):
    """Row i of x: position, velocity (3 each), mass, radius, friction coefficient."""
    i = wp.tid()
    q = wp.vec3(x[i, 0], x[i, 1], x[i, 2])
    qd = wp.vec3(x[i, 3], x[i, 4], x[i, 5])
    loss[i] = wp.dot(contact_force(p, q, qd, x[i, 6], x[i, 7], x[i, 8]), W_FORCE)


@wp.kernel(enable_backward=False)
def _contact_loss_adjoint(x: wp.array2d(dtype=wp.float32), p: SimParams, grad: wp.array2d(dtype=wp.float32)):
    i = wp.tid()
    q = wp.vec3(x[i, 0], x[i, 1], x[i, 2])
    qd = wp.vec3(x[i, 3], x[i, 4], x[i, 5])
    adj_q, adj_qd = flat_contact_force_adjoint(p, q, qd, x[i, 6], x[i, 7], x[i, 8], W_FORCE)
    for k in range(3):
        grad[i, k] = adj_q[k]
        grad[i, 3 + k] = adj_qd[k]


def _loss(kernel, x: np.ndarray, *extra) -> np.ndarray:
    out = wp.zeros(len(x), dtype=wp.float32, device="cpu")
    xs = wp.array(x, dtype=wp.float32, device="cpu")
    wp.launch(kernel, dim=len(x), inputs=[xs, *extra], outputs=[out], device="cpu")
    return out.numpy().astype(np.float64)


def _central_differences(kernel, x: np.ndarray, columns: int, *extra, h: float = 1e-3) -> np.ndarray:
    g = np.zeros((len(x), columns))
    for k in range(columns):
        e = np.zeros_like(x)
        e[:, k] = h
        g[:, k] = (_loss(kernel, x + e, *extra) - _loss(kernel, x - e, *extra)) / (2 * h)
    return g


def _generated(kernel, x: np.ndarray, *extra) -> np.ndarray:
    xs = wp.array(x, dtype=wp.float32, device="cpu", requires_grad=True)
    out = wp.zeros(len(x), dtype=wp.float32, device="cpu", requires_grad=True)
    tape = wp.Tape()
    with tape:
        wp.launch(kernel, dim=len(x), inputs=[xs, *extra], outputs=[out], device="cpu")
    tape.backward(grads={out: wp.ones(len(x), dtype=wp.float32, device="cpu")})
    return xs.grad.numpy().astype(np.float64)


def _hand(kernel, x: np.ndarray, columns: int, *extra) -> np.ndarray:
    grad = wp.zeros((len(x), columns), dtype=wp.float32, device="cpu")
    wp.launch(kernel, dim=len(x), inputs=[wp.array(x, dtype=wp.float32, device="cpu"), *extra, grad], device="cpu")
    return grad.numpy().astype(np.float64)


def _spring_inputs(count: int = 16, *, capped: bool = False) -> np.ndarray:
    """Rows for :func:`_spring_loss`. ``capped``: every other row is held at its cap (its spring squeezed
    0.25 m, the cap half its force's magnitude), the others free (the cap 10 N above their force);
    otherwise no cap (inf). Every row is far from the kink and from a zero force, next to which the
    differences' steps would cross it."""
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [
            rng.normal(0, 0.3, (count, 12)),
            rng.uniform(0.1, 0.5, (count, 1)),
            rng.uniform(50, 200, (count, 1)),
            rng.uniform(0.5, 2, (count, 1)),
            np.full((count, 1), np.inf),
        ],
        axis=1,
    )
    if capped:
        d = x[:, 3:6] - x[:, 0:3]
        length = np.linalg.norm(d, axis=1)
        held = np.arange(count) % 2 == 0
        x[held, 12] = length[held] + 0.25
        rel_v = ((x[:, 9:12] - x[:, 6:9]) * d).sum(1) / length
        raw = np.abs(x[:, 13] * (length - x[:, 12]) + x[:, 14] * rel_v)
        x[:, 15] = np.where(held, 0.5 * raw, raw + 10.0)
    return x.astype(np.float32)


SPRING_CAPS = pytest.mark.parametrize("capped", [False, True], ids=["unlimited", "capped"])


@SPRING_CAPS
def test_spring_force_adjoint_matches_central_differences(capped):
    """spring_force_adjoint is d/d (positions, velocities, natural length) of the spring law (finite differences),
    with and without a force cap."""
    x = _spring_inputs(capped=capped)
    hand = _hand(_spring_loss_adjoint, x, 13)
    fd = _central_differences(_spring_loss, x, 13)
    np.testing.assert_allclose(hand, fd, rtol=FD_RTOL, atol=FD_RTOL * np.abs(fd).max())


@SPRING_CAPS
def test_spring_force_adjoint_equals_warps_generated_adjoint(capped):
    """spring_force_adjoint agrees with Warp's generated adjoint of physics.spring_force to float32 round-off."""
    x = _spring_inputs(capped=capped)
    hand = _hand(_spring_loss_adjoint, x, 13)
    generated = _generated(_spring_loss, x)[:, :13]
    np.testing.assert_allclose(hand, generated, rtol=GENERATED_RTOL, atol=GENERATED_RTOL * np.abs(generated).max())


def test_a_capped_spring_has_no_gradient_through_its_stiffness_or_natural_length():
    """Held at the cap, the force does not depend on the natural length (d/d natural = 0); free, it does."""
    x = _spring_inputs(capped=True)
    hand = _hand(_spring_loss_adjoint, x, 13)
    held, free = hand[0::2, 12], hand[1::2, 12]
    assert np.all(held == 0.0)
    assert np.all(np.abs(free) > 1.0)


@pytest.mark.parametrize(
    "command_range", [(-0.95, -0.05), (0.05, 0.95), (1.05, 2.0)], ids=["contract", "extend", "clamped"]
)
def test_muscle_natural_next_adjoint_matches_central_differences_and_warp(command_range):
    """The activation lag's adjoint: d/d (natural, command) by finite differences and Warp (0 beyond the clamp)."""
    rng = np.random.default_rng(1)
    n = 8
    x = np.stack(
        [
            rng.uniform(0.1, 0.3, n),
            rng.uniform(*command_range, n),
            rng.uniform(0.1, 0.3, n),
            rng.uniform(0.5, 0.9, n),
            rng.uniform(1.1, 1.8, n),
            rng.uniform(0.02, 0.1, n),
            np.full(n, 1e-3),
        ],
        axis=1,
    ).astype(np.float32)
    hand = _hand(_muscle_loss_adjoint, x, 2)
    fd = _central_differences(_muscle_loss, x, 2, h=1e-2)  # piecewise linear: h only has to stay inside a piece
    np.testing.assert_allclose(hand, fd, rtol=FD_RTOL, atol=5e-6)
    np.testing.assert_allclose(hand, _generated(_muscle_loss, x)[:, :2], rtol=GENERATED_RTOL, atol=1e-9)


def _contact_inputs(speeds: tuple[float, float], count: int = 16) -> np.ndarray:
    """Nodes 0.5–3 mm deep (radius 2 cm), sinking or rising, sliding at a speed in ``speeds`` [m/s]."""
    rng = np.random.default_rng(2)
    speed, angle = rng.uniform(*speeds, count), rng.uniform(0, 2 * np.pi, count)
    x = np.stack(
        [
            rng.normal(0, 0.3, count),
            0.02 - rng.uniform(5e-4, 3e-3, count),
            rng.normal(0, 0.3, count),
            speed * np.cos(angle),
            rng.uniform(-0.05, 0.05, count),
            speed * np.sin(angle),
            rng.uniform(0.2, 1.0, count),
            np.full(count, 0.02),
            rng.uniform(0.5, 1.0, count),
        ],
        axis=1,
    )
    return x.astype(np.float32)


def test_flat_contact_force_adjoint_matches_central_differences():
    """flat_contact_force_adjoint is d/d (position, velocity) of the contact law while sliding (finite differences)."""
    p = sim_params(SimOptions())
    x = _contact_inputs((0.05, 0.5))
    hand = _hand(_contact_loss_adjoint, x, 6, p)
    fd = _central_differences(_contact_loss, x, 6, p, h=1e-4)
    np.testing.assert_allclose(hand, fd, rtol=FD_RTOL, atol=FD_RTOL * np.abs(fd).max())


@pytest.mark.parametrize("speeds", [(0.05, 0.5), (1e-5, 1e-4), (0.0, 0.0)], ids=["sliding", "stopping", "still"])
def test_flat_contact_force_adjoint_equals_warps_generated_adjoint(speeds):
    """Sliding, friction capped to stop the node within a step, at rest, and clear of the ground: as Warp's adjoint."""
    p = sim_params(SimOptions())
    x = _contact_inputs(speeds)
    x[:4, 1] = 0.03  # above the ground: no force, no gradient
    hand = _hand(_contact_loss_adjoint, x, 6, p)
    generated = _generated(_contact_loss, x, p)[:, :6]
    assert np.all(hand[:4] == 0)
    np.testing.assert_allclose(hand, generated, rtol=GENERATED_RTOL, atol=GENERATED_RTOL * np.abs(generated).max())


@pytest.mark.parametrize("task", ["walk", "walk-efficient"])
def test_hand_written_adjoints_equal_the_tape_engines_generated_ones(task):
    """Replay engine (hand-written spring, CPG, contact adjoints) == Warp's generated ones (tape, replay-generated)."""
    spec = builtin_creature("quadruped-3d")
    rng = np.random.default_rng(0)
    progs = [
        CpgProgram.from_vector(rng.random(CpgConfig().dimension(spec.channel_count)), spec.channel_count)
        for _ in range(3)
    ]
    settings = GradientSettings(checkpoint_steps=40)
    replay = DiffSimulator(spec, Task(task), seconds=0.2, device="cpu", settings=settings).gradient(progs)
    for engine in ("tape", "replay-generated"):
        reference = DiffSimulator(spec, Task(task), seconds=0.2, device="cpu", settings=settings, engine=engine)
        for a, b in zip(replay.gradients, reference.gradient(progs).gradients, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5 * np.abs(b).max(), err_msg=engine)


@pytest.mark.parametrize("creature", ["inchworm-2d", "quadruped-3d"])
def test_hand_written_opcode_command_adjoint_equals_warps_generated_one(creature):
    """Replay engine with the hand-written op-code command adjoint (smooth slot boundaries, wave ops, claws,
    1- and 2-slot programs, several loops) == Warp's generated adjoint (replay-generated and tape)."""
    from crawlies.optim.genomes import OP_CLOSE, OP_CONTRACT, OP_EXTEND, OP_OPEN, Op, OpcodeConfig, OpcodeProgram

    spec = builtin_creature(creature)
    rng = np.random.default_rng(3)
    config = OpcodeConfig(min_ops=3, max_ops=6, min_duration=0.02, max_duration=0.06)
    progs = [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws), config) for _ in range(4)]
    claw = (Op(OP_CLOSE, 0, 1.0, 0.05), Op(OP_OPEN, 0, 1.0, 0.04)) if spec.claws else ()
    progs += [OpcodeProgram((Op(OP_CONTRACT, 0, 0.7, 0.07),)),
              OpcodeProgram((Op(OP_EXTEND, 1, 0.4, 0.03), Op(OP_CONTRACT, 1, 0.9, 0.05), *claw))]
    settings = GradientSettings(temperature=0.015, checkpoint_steps=40)
    kwargs = {"seconds": 0.25, "device": "cpu", "settings": settings}
    hand = DiffSimulator(spec, Task("walk"), **kwargs)
    launches, _ = hand._prepare(hand._buffers_for(len(progs), hand.segment_steps(len(progs))), progs, adjoint=True)
    assert launches.calls[0].adjoint_kernel is not None  # the hand-written one really runs
    replay = hand.gradient(progs)
    assert all(np.abs(g).max() > 0 for g in replay.gradients)
    for engine in ("replay-generated", "tape"):
        reference = DiffSimulator(spec, Task("walk"), engine=engine, **kwargs).gradient(progs)
        for a, b in zip(replay.gradients, reference.gradients, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5 * np.abs(b).max(), err_msg=engine)
