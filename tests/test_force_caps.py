"""Muscle force caps and angular torque caps against closed forms, the NumPy reference and every kernel path."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import warp as wp
from conftest import arm_creature

from crawlies.creatures import CreatureBuilder
from crawlies.creatures.format import creature_file_text, load_creature, spec_from_dict, spec_to_dict
from crawlies.creatures.spec import CreatureFormatError
from crawlies.kernels.backends import fused as fused_backend
from crawlies.kernels.backends.contract import new_state
from crawlies.kernels.control import compile_control
from crawlies.kernels.model import compile_model
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import sim_params
from crawlies.kernels.reference import ReferenceSim
from crawlies.kernels.simulate import simulate

FREE = SimOptions(gravity=0.0, max_distance=1e4)


def capped(spec, max_force: float = math.inf, max_torque: float = math.inf):
    """``spec`` with every muscle's force and every angular spring's torque capped."""
    return replace(
        spec,
        muscles=tuple(replace(m, max_force=max_force) for m in spec.muscles),
        angular_springs=tuple(replace(s, max_torque=max_torque) for s in spec.angular_springs),
    )


def _arm(dims: int):
    """The arm of conftest, resting on the ground."""
    return arm_creature(dims, height=0.052)


# Caps low enough to bind while the arm's actuators drive it: the tests that use them check that capping
# changes the motion.
ARM_FORCE, ARM_TORQUE = 2.0, 0.05


def test_a_capped_muscle_pulls_with_its_cap_the_discrete_closed_form():
    """A muscle stretched far past its cap pulls both ends with exactly the cap: each node's position follows
    symplectic Euler under a constant acceleration F/m, x_n = x_0 ± (F/m) dt² n(n+1)/2."""
    b = CreatureBuilder(3, "dumbbell")
    m1, m2, cap = 1.0, 0.5, 2.0
    i = b.node((0.0, 1.0, 0.0), mass=m1)
    j = b.node((1.0, 1.0, 0.0), mass=m2)
    b.muscle(i, j, stiffness=400.0, damping=3.0, rest_length=0.4, max_force=cap)  # ~240 N uncapped
    spec = b.build()
    seconds = 0.2
    traj = simulate(spec, seconds=seconds, options=FREE, record_every=10)[0]
    n = np.arange(traj.frame_count) * 10
    steps = n * (n + 1) / 2 * FREE.dt**2
    np.testing.assert_allclose(traj.positions[:, 0, 0], cap / m1 * steps, rtol=1e-5, atol=5e-6)
    np.testing.assert_allclose(traj.positions[:, 1, 0], 1.0 - cap / m2 * steps, rtol=1e-5, atol=5e-6)
    uncapped = simulate(capped(spec), seconds=seconds, options=FREE, record_every=10)[0]
    assert uncapped.positions[-1, 1, 0] < traj.positions[-1, 1, 0] - 0.1  # the cap changed the motion


def test_a_capped_angular_spring_pushes_its_arms_with_cap_over_arm_length():
    """Bent far from its target, a joint's torque is the cap: after one step each arm end moves perpendicular
    to its arm, toward closing the angle, at dt · cap / (arm · m) (2D and 3D); the vertex takes the reaction."""
    cap, dt = 0.2, FREE.dt
    for dims in (2, 3):
        b = CreatureBuilder(dims, "elbow")
        i = b.node((0.3, 1.0, 0.0), mass=0.2)
        j = b.node((0.0, 1.0, 0.0), mass=0.3)
        k = b.node((0.0, 1.5, 0.0), mass=0.4)
        b.bone(j, i)
        b.bone(j, k)
        b.angular_spring(i, j, k, stiffness=50.0, damping=0.0, target=0.5, max_torque=cap)  # ~54 N m uncapped
        spec = b.build()
        cm = compile_model(spec, "cpu")
        control = compile_control(cm, [np.zeros((1, 0))], 1.0)
        state = fused_backend.rollout(fused_backend.prepare(cm), control, sim_params(FREE), new_state(cm), 1)
        v = state.node_qd.numpy()
        np.testing.assert_allclose(v[0], [0.0, cap * dt / (0.3 * 0.2), 0.0], rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(v[2], [cap * dt / (0.5 * 0.4), 0.0, 0.0], rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose((spec.masses[:, None] * v).sum(0), 0.0, atol=1e-9)


def test_saturate_caps_magnitudes_and_passes_nan_and_unlimited_values_through():
    from crawlies.kernels.physics import saturate

    @wp.kernel
    def apply(x: wp.array(dtype=float), limit: wp.array(dtype=float), out: wp.array(dtype=float)):
        i = wp.tid()
        out[i] = saturate(x[i], limit[i])

    x = np.array([5.0, -5.0, 1.5, -1.5, np.nan, 0.1 + 1e-7, -3e38, 2.0], np.float32)
    limit = np.array([2.0, 2.0, 2.0, 2.0, 2.0, np.inf, np.inf, 2.0], np.float32)
    out = wp.zeros(len(x), dtype=float, device="cpu")
    wp.launch(apply, dim=len(x), inputs=[wp.array(x, device="cpu"), wp.array(limit, device="cpu"), out], device="cpu")
    got = out.numpy()
    np.testing.assert_array_equal(got[[0, 1, 2, 3, 7]], [2.0, -2.0, 1.5, -1.5, 2.0])
    assert np.isnan(got[4])
    assert got[5].tobytes() == x[5].tobytes() and got[6] == x[6]


@pytest.mark.parametrize("dims", [2, 3])
def test_capped_step_matches_numpy_reference(device, dims):
    """240 actuated steps of the arm with binding caps agree with the independent NumPy reference (later, a
    contact switch lets float32 and float64 part ways, with or without caps)."""
    spec = capped(_arm(dims), ARM_FORCE, ARM_TORQUE)
    rng = np.random.default_rng(3)
    steps = 240
    commands = np.repeat(rng.uniform(-1, 1, (6, spec.actuator_count)), steps // 6, axis=0)  # one row per step
    opts = SimOptions()
    traj = simulate(spec, controls=commands, seconds=steps * opts.dt, device=device, options=opts)[0]
    free = simulate(capped(spec), controls=commands, seconds=steps * opts.dt, device=device, options=opts)[0]
    assert np.abs(free.positions[-1] - traj.positions[-1]).max() > 0.01  # the caps bind
    ref = ReferenceSim(spec, 1, opts)
    st = ref.initial_state()
    for k in range(steps):
        st = ref.step(st, commands[k][None])
        np.testing.assert_allclose(traj.positions[k + 1], st.q[0], atol=5e-6, err_msg=f"step {k}")


def _rollouts(spec, device):
    rng = np.random.default_rng(7)
    tables = [rng.uniform(-1, 1, (8, spec.channel_count)) for _ in range(3)]
    cm = compile_model([spec] * 3, device)
    return cm, compile_control(cm, tables, 0.8), sim_params(SimOptions())


@pytest.mark.parametrize("dims", [2, 3])
def test_unrolled_kernel_with_caps_is_bit_identical_to_fused_on_cpu(dims):
    """The morphology-specialised kernel bakes the caps in (``wp.inf`` where there is none) and gives the
    fused kernel's state bit for bit."""
    from crawlies.kernels.backends import unrolled as unrolled_backend
    from crawlies.kernels.backends.unrolled import _f, kernel_source

    spec = capped(_arm(dims), ARM_FORCE, ARM_TORQUE)
    cm, control, params = _rollouts(spec, "cpu")
    fused = fused_backend.rollout(fused_backend.prepare(cm), control, params, new_state(cm), 800)
    unrolled = unrolled_backend.rollout(unrolled_backend.prepare(cm), control, params, new_state(cm), 800)
    for f in ("node_q", "node_qd", "spring_natural", "world_work"):
        np.testing.assert_array_equal(getattr(unrolled, f).numpy(), getattr(fused, f).numpy(), err_msg=f)
    source = kernel_source(spec, "k")
    assert source.count(f", {_f(ARM_FORCE)})") == 2 and source.count(", wp.inf)") == 5  # bones stay uncapped
    assert source.count(f", {_f(ARM_TORQUE)}, {dims})") == 4


@pytest.mark.parametrize("split", [False, True], ids=["gather", "split"])
@pytest.mark.parametrize("dims", [2, 3])
def test_tiled_kernel_with_caps_matches_fused(device, dims, split, monkeypatch):
    """Both layouts of the block-per-world kernel apply the caps as the fused kernel does."""
    import crawlies.kernels.backends.tiled as tiled

    monkeypatch.setattr(tiled, "SPLIT", split)
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    spec = capped(_arm(dims), ARM_FORCE, ARM_TORQUE)
    cm, control, params = _rollouts(spec, device)
    fused = fused_backend.rollout(fused_backend.prepare(cm), control, params, new_state(cm), 800)
    out = tiled.rollout(tiled.build_incidence(cm), control, params, new_state(cm), 800)
    assert not fused.world_failed.numpy().any()
    np.testing.assert_allclose(out.node_q.numpy(), fused.node_q.numpy(), atol=1e-4)
    np.testing.assert_allclose(out.world_work.numpy(), fused.world_work.numpy(), rtol=1e-3, atol=1e-6)


def test_capped_actuator_work_is_cap_times_the_closing_speeds():
    """A muscle held at its cap while it shortens does work F · Σ |rel_v_n| dt, with rel_v_n = n a dt
    (a = F/m₁ + F/m₂; power uses each step's starting velocities): F a dt² N(N − 1)/2."""
    b = CreatureBuilder(3, "dumbbell")
    i = b.node((0.0, 1.0, 0.0), mass=1.0)
    j = b.node((1.0, 1.0, 0.0), mass=0.5)
    force = 1.5
    b.muscle(i, j, stiffness=400.0, damping=0.0, rest_length=0.4, max_force=force)
    cm = compile_model(b.build(), "cpu")
    n, dt, a = 200, FREE.dt, force / 1.0 + force / 0.5
    control = compile_control(cm, [np.zeros((1, 1))], 1.0)
    state = fused_backend.rollout(fused_backend.prepare(cm), control, sim_params(FREE), new_state(cm), n)
    q = state.node_q.numpy()
    assert 1.0 - (q[1, 0] - q[0, 0]) == pytest.approx(a * dt**2 * n * (n + 1) / 2, rel=1e-4)
    assert state.world_work.numpy()[0] == pytest.approx(force * a * dt**2 * n * (n - 1) / 2, rel=1e-4)


def test_a_blow_up_under_a_cap_is_still_flagged(device):
    """A cap too high to tame a too-stiff muscle does not hide its blow-up: the world is failed."""
    b = CreatureBuilder(2, "unstable-capped")
    i, j = b.node((0.0, 0.05), mass=0.01), b.node((0.2, 0.05), mass=0.01)
    b.muscle(i, j, stiffness=1e7, rest_length=0.1, max_force=1e30)
    traj = simulate(b.build(), seconds=0.5, device=device)[0]
    assert traj.failed


def test_differentiable_rollout_with_caps_gradients():
    """With binding caps the replay engine's hand-written spring adjoint equals Warp's generated one (tape),
    and both match central differences."""
    from test_diff import _cpg, _cpg_central_differences, _relative_error

    from crawlies.creatures.library import builtin_creature
    from crawlies.kernels.gradient.simulator import DiffSimulator
    from crawlies.kernels.tasks import Task

    base = builtin_creature("biped-2d")
    spec = capped(base, 5.0)
    prog = _cpg(spec)
    kwargs = {"seconds": 0.1, "device": "cpu"}
    replay = DiffSimulator(spec, Task("walk"), **kwargs)
    tape = DiffSimulator(spec, Task("walk"), engine="tape", **kwargs)
    g = replay.gradient([prog])
    assert g.score.fitness[0] != DiffSimulator(base, Task("walk"), **kwargs).rollout([prog]).score.fitness[0]
    np.testing.assert_allclose(g.gradients[0], tape.gradient([prog]).gradients[0], rtol=1e-4, atol=1e-8)
    assert _relative_error(g.gradients[0], _cpg_central_differences(replay, prog)) < 0.05


# -- the creature format ---------------------------------------------------------------------------------
def test_caps_round_trip_and_the_default_is_left_out_of_files():
    spec = capped(_arm(3), 12.5, 0.75)
    for suffix in (".toml", ".json"):
        text = creature_file_text(spec, suffix)
        assert "max_force" in text and "max_torque" in text
    again = spec_from_dict(spec_to_dict(spec))
    assert again == spec
    plain = _arm(3)
    data = spec_to_dict(plain)
    assert all("max_force" not in m for m in data["muscles"])
    assert all("max_torque" not in s for s in data["angular_springs"])
    json.loads(creature_file_text(plain, ".json"))  # standard JSON: no Infinity
    assert spec_from_dict(data) == plain
    assert load_creature("quadruped-3d").muscles[0].max_force == math.inf


@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), "strong", True])
@pytest.mark.parametrize("element,field", [("muscles", "max_force"), ("angular_springs", "max_torque")])
def test_bad_caps_name_the_element_and_field(element, field, value):
    data = spec_to_dict(_arm(2))
    data[element][1][field] = value
    kind = element[:-1]
    with pytest.raises(CreatureFormatError, match=rf"{kind} 1: field '{field}'"):
        spec_from_dict(data, source="arm.toml")


def test_toml_inf_means_no_cap():
    text = creature_file_text(capped(_arm(2), 3.0), ".toml").replace("max_force = 3.0", "max_force = inf")
    import tomllib

    spec = spec_from_dict(tomllib.loads(text))
    assert all(m.max_force == math.inf for m in spec.muscles)


def test_with_muscle_caps_scales_each_muscles_isometric_strength():
    worm = load_creature("worm-2d")
    weak = worm.with_muscle_caps(0.5)
    for m, w in zip(worm.muscles, weak.muscles, strict=True):
        assert m.isometric_force == pytest.approx(m.stiffness * (1 - m.min_ratio) * m.rest_length)
        assert w.max_force == 0.5 * m.isometric_force and replace(w, max_force=math.inf) == m
    assert weak.bones == worm.bones and worm.with_muscle_caps(math.inf) == worm
    for bad in (0.0, -1.0, float("nan"), "half", True):
        with pytest.raises(CreatureFormatError, match="fraction"):
            worm.with_muscle_caps(bad)


def test_an_evolved_run_of_a_capped_creature_replays_exactly(tmp_path):
    """best.json carries the caps (in its creature), so replay re-simulates the capped body: the logged fitness,
    bit for bit, and not the uncapped body's."""
    import crawlies

    spec = load_creature("worm-2d").with_muscle_caps(0.3)
    result = crawlies.evolve(spec, population=6, generations=2, seconds=0.5, seed=2, device="cpu", out=tmp_path)
    doc = json.loads((tmp_path / "best.json").read_text())
    assert all(m["max_force"] == pytest.approx(0.3 * w.isometric_force)
               for m, w in zip(doc["creature"]["muscles"], load_creature("worm-2d").muscles, strict=True))
    again = crawlies.replay(tmp_path, device="cpu")
    assert again.fitness == again.logged_fitness == result.fitness
    assert again.creature == spec
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.tasks import Task

    uncapped = Evaluator(load_creature("worm-2d"), Task("walk"), seconds=0.5, device="cpu").evaluate([result.program])
    assert uncapped.fitness[0] != result.fitness
