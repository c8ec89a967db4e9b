"""Every forward backend implements the one rollout contract and agrees with the others; the step's shared
pieces (kernels/step.py) are what every path calls, and they match their NumPy formulas."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from conftest import arm_creature

from crawlies.creatures.format import load_creature
from crawlies.kernels import step
from crawlies.kernels.backends import BACKENDS, backend, fused
from crawlies.kernels.backends.contract import Recording, new_recording, new_state
from crawlies.kernels.backends.unrolled import kernel_source
from crawlies.kernels.control import CONTROL_CPG, CONTROL_OPCODES, CONTROL_TREES, compile_control
from crawlies.kernels.model import compile_model
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import SimParams, sim_params

KERNELS = Path(__file__).resolve().parents[1] / "kernels"
STATE = ("node_q", "node_qd", "spring_natural", "claw_grip", "world_failed", "world_failed_step", "world_work",
         "world_com_max_y")


@pytest.fixture(autouse=True)
def cpu_blocks(monkeypatch):
    """The tiled backend's blocks emulated on the CPU (it is CUDA's; here it is checked for logic)."""
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)


def _population(spec, count, seconds, seed, device="cpu"):
    cm = compile_model([spec] * count, device)
    rng = np.random.default_rng(seed)
    tables = [rng.uniform(-1, 1, (12, spec.channel_count)) for _ in range(count)]
    return cm, compile_control(cm, tables, seconds), sim_params(SimOptions())


@pytest.mark.parametrize("name", sorted(BACKENDS))
@pytest.mark.parametrize("creature", ["crab-3d", "arm-3d"])
def test_every_backend_runs_the_contract_and_agrees_with_fused(name, creature, device):
    """prepare → rollout(model, control, params, state, steps, record=...) returns the state it was given, with
    the fused backend's final state and recorded positions: on the CPU bit for bit for per-step and unrolled
    (same arithmetic in the same order), to float32 summation-order tolerance for tiled (forces gathered per
    node) and on CUDA (whose compiler may contract multiply-adds differently per kernel)."""
    spec = arm_creature(3, claw=True) if creature == "arm-3d" else load_creature(creature)
    cm, control, params = _population(spec, 3, 0.6, seed=2, device=device)
    steps, every = 600, 25
    want_record = new_recording(cm, steps, every)
    want = fused.rollout(fused.prepare(cm), control, params, new_state(cm), steps, record=want_record)
    chosen = backend(name)
    state = new_state(cm)
    record = new_recording(cm, steps, every)
    got = chosen.rollout(chosen.prepare(cm), control, params, state, steps, record=record)
    assert got is state
    moved = np.abs(want.node_q.numpy() - new_state(cm).node_q.numpy()).max()
    assert moved > 0.01  # a motion, not the rest pose
    exact = name != "tiled" and device == "cpu"
    for field in STATE:
        a, b = getattr(got, field).numpy(), getattr(want, field).numpy()
        if not exact and a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4, err_msg=field)
        else:
            np.testing.assert_array_equal(a, b, err_msg=field)
    if not exact:
        np.testing.assert_allclose(record.node_q.numpy(), want_record.node_q.numpy(), atol=1e-4)
    else:
        np.testing.assert_array_equal(record.node_q.numpy(), want_record.node_q.numpy())


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_every_backend_refuses_what_it_cannot_do(name):
    """Negative steps, a too-short recording and (for position-only backends) a full recording: one clear error."""
    spec = load_creature("worm-2d")
    cm, control, params = _population(spec, 2, 0.1, seed=0)
    chosen = backend(name)
    model = chosen.prepare(cm)
    with pytest.raises(ValueError, match="steps"):
        chosen.rollout(model, control, params, new_state(cm), -1)
    short = Recording(10, wp.zeros((3, cm.node_count), dtype=wp.vec3, device="cpu"))
    with pytest.raises(ValueError, match="record"):
        chosen.rollout(model, control, params, new_state(cm), 100, record=short)
    full = new_recording(cm, 100, 10, full=True)
    if chosen.RECORDS_FULL:
        chosen.rollout(model, control, params, new_state(cm), 100, record=full)
        assert np.abs(full.spring_length.numpy()[-1] - 1.0).max() > 0  # muscle lengths were written
    else:
        with pytest.raises(ValueError, match="node positions only"):
            chosen.rollout(model, control, params, new_state(cm), 100, record=full)
    with pytest.raises(ValueError, match="backend: expected one of"):
        backend("warp-per-world")


def test_the_step_pieces_are_spelled_once():
    """No rollout path re-spells the failure bound, the actuator power or the control clock: those live in
    kernels/step.py, and the generated unrolled source calls them too."""
    patterns = {
        "failure bound": r"max_distance \* p\.max_distance",
        "muscle power": r"wp\.abs\(wp\.length\(f\w*\) \* r",
        "control clock": r"step % p\.control_every",
        "command lag": r"time_constant \+ dt",
    }
    for path in [*KERNELS.glob("*.py"), *KERNELS.glob("backends/*.py"), *KERNELS.glob("gradient/*.py")]:
        if path.name == "step.py":
            continue
        text = path.read_text()
        for what, pattern in patterns.items():
            if path.name == "adjoints.py" and what == "command lag":
                continue  # the hand-written adjoints are the one deliberate mirror (of the lag's derivative)
            assert not re.search(pattern, text), f"{path.name} spells the {what} itself"
    spec = arm_creature(3, claw=True)
    for kind in (CONTROL_CPG, CONTROL_OPCODES, CONTROL_TREES):
        source = kernel_source(spec, "k", kind)
        for call in ("node_in_bounds(", "world_fails(", "muscle_natural_next(", "muscle_power(", "torque_power(",
                     "add_work(", "control_due(", "frame_after("):
            assert call in source, (kind, call)
        for what, pattern in patterns.items():
            assert not re.search(pattern, source), f"the generated source spells the {what} itself"


@wp.kernel
def _step_pieces(p: SimParams, q: wp.array(dtype=wp.vec3), out: wp.array2d(dtype=wp.float32)):
    i = wp.tid()
    a = q[3 * i]
    b = q[3 * i + 1]
    v = q[3 * i + 2]
    ratio, contact = step.spring_sensor(p, a, b, 0.5, 0.05, 0.07)
    out[i, 0] = ratio
    out[i, 1] = contact
    out[i, 2] = step.angular_sensor(a, b, wp.vec3(0.0, 0.0, 0.0), wp.vec3(0.3, 0.4, 0.0))
    grip_ratio, claw_contact = step.claw_sensor(p, a, 0.05, i % 2)
    out[i, 3] = grip_ratio
    out[i, 4] = claw_contact
    out[i, 5] = step.body_tilt(a, b, 0.1)
    out[i, 6] = step.muscle_power(v, -0.7)
    out[i, 7] = float(step.node_in_bounds(p, a, v))
    out[i, 8] = step.muscle_natural_next(0.9, v[0], 1.0, 0.6, 1.4, 0.05, p.dt)
    out[i, 9] = step.control_time(p, i * 7)
    out[i, 10] = float(step.frame_after(i * 7, 5))


def test_the_step_pieces_match_their_numpy_formulas():
    """Sensors, power, bound, muscle lag, clock and frame index against NumPy written from their definitions."""
    options = SimOptions(max_distance=1.5, max_speed=2.0, control_every=3)
    rng = np.random.default_rng(3)
    n = 64
    q = rng.uniform(-1.2, 1.2, (3 * n, 3)).astype(np.float32)
    q[0::3, 1] = rng.uniform(-0.05, 0.2, n)  # feet near the ground: contacts on and off
    out = wp.zeros((n, 11), dtype=wp.float32, device="cpu")
    wp.launch(_step_pieces, dim=n, inputs=[sim_params(options), wp.array(q, dtype=wp.vec3, device="cpu"), out],
              device="cpu")
    got = out.numpy()
    a, b, v = q[0::3].astype(np.float64), q[1::3].astype(np.float64), q[2::3].astype(np.float64)
    i = np.arange(n)
    np.testing.assert_allclose(got[:, 0], np.linalg.norm(b - a, axis=1) / 0.5, rtol=1e-6)
    np.testing.assert_array_equal(got[:, 1], ((0.05 - a[:, 1] > 0) | (0.07 - b[:, 1] > 0)).astype(float))
    np.testing.assert_allclose(got[:, 2], np.linalg.norm(a - b, axis=1) / 0.5, rtol=1e-6)
    np.testing.assert_array_equal(got[:, 3], np.where(i % 2 == 1, 0.0, 1.0))
    near = 0.05 - a[:, 1] > -options.claw_contact_margin
    np.testing.assert_array_equal(got[:, 4], near.astype(float))
    d = a - b
    np.testing.assert_allclose(got[:, 5], np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2])) - 0.1, atol=1e-6)
    np.testing.assert_allclose(got[:, 6], np.linalg.norm(v, axis=1) * 0.7, rtol=1e-6)
    inside = ((a**2).sum(1) < 1.5**2) & ((v**2).sum(1) < 2.0**2)
    assert 0 < inside.sum() < n
    np.testing.assert_array_equal(got[:, 7], inside.astype(float))
    u = np.clip(v[:, 0], -1, 1)
    target = np.where(u >= 0, 1 + u * 0.4, 1 + u * 0.4)
    dt = options.dt
    np.testing.assert_allclose(got[:, 8], 0.9 + dt / (0.05 + dt) * (target - 0.9), rtol=1e-6)
    np.testing.assert_allclose(got[:, 9], (i * 7 - (i * 7) % 3) * dt, rtol=1e-6)
    np.testing.assert_array_equal(got[:, 10], np.where((i * 7 + 1) % 5 == 0, (i * 7 + 1) // 5, -1))
    assert math.isclose(float(got[1, 9]), 6 * dt, rel_tol=1e-6)  # step 7 holds the command of step 6


def test_a_recording_the_kernel_would_overrun_is_refused():
    """A full recording whose muscle-length rows are too few, and a continued rollout (step0) whose frames would run
    past the recording's end: refused before the launch, not written out of bounds."""
    spec = load_creature("worm-2d")
    cm, control, params = _population(spec, 1, 0.2, seed=0)
    model = fused.prepare(cm)
    full = new_recording(cm, 100, 10, full=True)
    full.spring_length = wp.zeros((2, 1), dtype=wp.float32, device="cpu")
    with pytest.raises(ValueError, match="spring_length: expected shape"):
        fused.rollout(model, control, params, new_state(cm), 100, record=full)
    with pytest.raises(ValueError, match="record"):
        fused.rollout(model, control, params, new_state(cm), 100, record=new_recording(cm, 100, 10), step0=100)
