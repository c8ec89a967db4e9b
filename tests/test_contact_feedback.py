"""Contact feedback of the CPG (Tegotae): a loaded foot holds its leg's phase short of lift-off, an unloaded one
does not; without feedback nothing changes; every forward backend runs it; files and the gait genome carry it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from crawlies.creatures import CreatureBuilder
from crawlies.creatures.format import load_creature
from crawlies.kernels.backends import backend, fused
from crawlies.kernels.backends.contract import new_state
from crawlies.kernels.control import compile_control
from crawlies.kernels.model import compile_model
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import sim_params
from crawlies.optim.genomes import CpgProgram, program_from_dict, program_to_dict
from crawlies.optim.genomes.gait import GaitConfig, gait_layout

FREQUENCY = 1.0  # [Hz]


def _resting_pair(height: float):
    """Two nodes joined by a muscle; node 0 (the "foot", 1 kg of the 1.2 kg) rests on the ground at height 0.05
    (its radius), or hangs ``height`` above it in a world without gravity when ``height`` > 0.05."""
    b = CreatureBuilder(3, "pair")
    foot = b.node((0.0, height, 0.0), mass=1.0)
    other = b.node((0.3, height, 0.0), mass=0.2)
    b.muscle(foot, other, stiffness=50.0)
    return b.build()


def _program(gain: float, leg_phase: float = 0.0) -> CpgProgram:
    return CpgProgram((FREQUENCY,), (0.0,), (0.0,), (0.0,), feedback=(gain,), foot=(0,), leg_phase=(leg_phase,))


def _run(spec, program, seconds: float, options: SimOptions):
    cm = compile_model([spec], "cpu")
    control = compile_control(cm, [program], seconds)
    return fused.rollout(fused.prepare(cm), control, sim_params(options), new_state(cm), options.steps_for(seconds))


def test_a_loaded_foot_holds_its_phase_at_the_tegotae_fixed_point():
    """dψ/dt = ω − σ N cos ψ: with σ N > ω the phase settles where cos ψ* = ω / (σ N), ψ* < 0 (just short of
    lift-off), N the foot's load in body weights (NumPy from the final state); with σ = 0 it runs free."""
    options = SimOptions()
    spec = _resting_pair(0.05)
    seconds, gain = 3.0, 40.0
    state = _run(spec, _program(gain), seconds, options)
    q = state.node_q.numpy()
    depth = max(0.05 - q[0, 1], 0.0)
    load = depth * options.ground_stiffness * 1.0 / (1.2 * options.gravity)
    assert 0.5 < load < 1.2  # the foot carries most of the body
    omega = 2 * math.pi * FREQUENCY
    t = seconds - options.dt  # the last control step's clock
    psi = omega * t - float(state.channel_lag.numpy()[0])
    wrapped = math.remainder(psi, 2 * math.pi)
    assert wrapped == pytest.approx(-math.acos(omega / (gain * load)), abs=0.02)
    free = _run(spec, _program(0.0), seconds, options)
    assert float(free.channel_lag.numpy()[0]) == 0.0


def test_an_unloaded_foot_leaves_the_phase_alone():
    """A foot that never touches the ground (no gravity, hung above it) gets no lag, whatever the gain."""
    options = SimOptions(gravity=0.0)
    state = _run(_resting_pair(0.5), _program(80.0), 1.0, options)
    assert float(state.channel_lag.numpy()[0]) == 0.0


def test_zero_gain_is_the_open_loop_program_bit_for_bit():
    """Feedback with every gain 0 moves the creature exactly as the same CPG without feedback."""
    spec = load_creature("quadruped-3d")
    layout = gait_layout(spec, GaitConfig(contact_feedback=True))
    x = np.random.default_rng(1).random(layout.dimension)
    x[layout.names.index("feedback gain")] = 0.0
    with_feedback = layout.program(x)
    open_loop = CpgProgram(with_feedback.frequency, with_feedback.amplitude, with_feedback.phase,
                           with_feedback.offset)
    a = _run(spec, with_feedback, 1.0, SimOptions())
    b = _run(spec, open_loop, 1.0, SimOptions())
    np.testing.assert_array_equal(a.node_q.numpy(), b.node_q.numpy())


@pytest.mark.parametrize("name", ["per-step", "unrolled", "tiled"])
def test_every_backend_runs_contact_feedback_like_fused(name, device, monkeypatch):
    """The lag and the motion agree with the fused backend: on the CPU bit for bit (per-step, unrolled), to
    summation-order tolerance over a short rollout (tiled, its blocks emulated; and every backend on CUDA)."""
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    spec = load_creature("quadruped-3d")
    layout = gait_layout(spec, GaitConfig(contact_feedback=True))
    rng = np.random.default_rng(2)
    programs = [layout.program(rng.random(layout.dimension)) for _ in range(3)]
    want = backend_like_fused(name, device, [spec] * 3, programs, ("node_q", "channel_lag", "world_work"))
    assert np.abs(want.channel_lag.numpy()).max() > 0.01  # the feedback acted


def backend_like_fused(name: str, device: str, specs, programs, fields: tuple[str, ...], steps: int = 500):
    """Roll ``programs`` out on backend ``name`` and on the fused one and check ``fields`` of the final states
    agree: bit for bit on the CPU (per-step, unrolled), to summation-order tolerance for the tiled backend (its
    blocks emulated on the CPU) and on CUDA. Returns the fused state."""
    cm = compile_model(list(specs), device)
    control = compile_control(cm, programs, steps * SimOptions().dt)
    params = sim_params(SimOptions())
    want = fused.rollout(fused.prepare(cm), control, params, new_state(cm), steps)
    chosen = backend(name)
    got = chosen.rollout(chosen.prepare(cm), control, params, new_state(cm), steps)
    for field in fields:
        if name == "tiled" or device != "cpu":
            np.testing.assert_allclose(getattr(got, field).numpy(), getattr(want, field).numpy(), atol=2e-3,
                                       err_msg=field)
        else:
            np.testing.assert_array_equal(getattr(got, field).numpy(), getattr(want, field).numpy(), err_msg=field)
    return want


def test_the_gait_genome_with_feedback():
    """Two more genes (gain, lift-off phase); each leg channel's foot is its leg's; a leg's phase gene moves its
    leg phase as it moves its channels' phases; without the option the genome is what it was."""
    spec = load_creature("quadruped-3d")
    plain = gait_layout(spec, GaitConfig())
    layout = gait_layout(spec, GaitConfig(contact_feedback=True, max_feedback=50.0))
    assert layout.dimension == plain.dimension + 2 and layout.names[-2:] == ("feedback gain", "lift-off phase")
    for leg in layout.legs:
        for j in leg.muscles:
            assert layout.feet[j] == leg.foot
    x = np.random.default_rng(3).random(layout.dimension)
    program = layout.program(x)
    assert program.feedback[0] == pytest.approx(50.0 * x[layout.names.index("feedback gain")])
    k = layout.names.index("leg 0 phase")
    y = x.copy()
    y[k] = min(1.0, x[k] + 0.1)
    moved = layout.program(y)
    j = layout.legs[0].muscles[0]
    shift = moved.phase[j] - program.phase[j]
    assert shift != 0 and moved.leg_phase[j] - program.leg_phase[j] == pytest.approx(shift)
    base = plain.program(x[: plain.dimension])
    assert not base.has_feedback and np.array_equal(plain.vector_gradient(np.ones((4, spec.channel_count))),
                                                    layout.vector_gradient(np.ones((4, spec.channel_count)))[:-2])


def test_a_feedback_program_round_trips_and_bad_feet_are_refused():
    """to_dict / from_dict keep gain, feet and leg phase (an open-loop program's dict has no such keys); a foot
    that is not a node index is one clear error."""
    program = _program(12.5, 0.25)
    again = program_from_dict(program_to_dict(program))
    assert again == program
    open_loop = program_to_dict(CpgProgram((1.0,), (0.5,), (0.0,), (0.0,)))
    assert "feedback" not in open_loop and open_loop["format_version"] == 2  # as before feedback existed
    assert program_to_dict(program)["format_version"] == 3  # a reader of version 2 refuses it, not runs it open-loop
    bad = program_to_dict(program) | {"foot": ["0"]}
    with pytest.raises(ValueError, match="foot"):
        program_from_dict(bad, source="best.json")
    with pytest.raises(ValueError, match="feedback, foot and leg_phase"):
        CpgProgram((1.0,), (0.5,), (0.0,), (0.0,), feedback=(1.0,), foot=(), leg_phase=())
    cm = compile_model([_resting_pair(0.05)], "cpu")
    with pytest.raises(ValueError, match="node indices"):
        compile_control(cm, [CpgProgram((1.0,), (0.0,), (0.0,), (0.0,), feedback=(1.0,), foot=(5,),
                                        leg_phase=(0.0,))], 1.0)


def test_the_gradient_path_refuses_contact_feedback():
    """The differentiable rollout cannot follow a phase that depends on contact: a clear error, not a wrong
    gradient."""
    from crawlies.kernels.gradient.simulator import DiffSimulator
    from crawlies.kernels.tasks import Task

    spec = load_creature("quadruped-3d")
    layout = gait_layout(spec, GaitConfig(contact_feedback=True))
    program = layout.program(np.full(layout.dimension, 0.5))
    sim = DiffSimulator(spec, Task("walk"), seconds=0.05, device="cpu")
    with pytest.raises(ValueError, match="contact feedback is not differentiable"):
        sim.gradient([program])


@pytest.mark.parametrize("option", [("contact_feedback", "not differentiable"), ("stance_warp", "no adjoint")])
@pytest.mark.parametrize("optimizer", ["grad", "hybrid", "nlopt:LD_MMA"])
def test_a_gradient_optimizer_with_contact_feedback_is_refused_before_the_run(optimizer, option, tmp_path, capsys):
    """`crawlies evolve --controller gait` with `[gait] contact_feedback = true` (or `stance_warp = true`, which has
    no adjoint yet) and a gradient-based optimizer is one error line naming the section, before anything is
    written; cmaes is accepted."""
    from crawlies.cli import main

    name, reason = option
    config = tmp_path / "feedback.toml"
    config.write_text(f"[gait]\n{name} = true\n")
    out = tmp_path / "run"
    argv = ["evolve", "--creature", "quadruped-3d", "--controller", "gait", "--config", str(config), "--out",
            str(out), "--dry-run"]
    assert main([*argv, "--optimizer", optimizer]) == 2
    err = capsys.readouterr().err
    assert f"[gait] {name}" in err and reason in err and err.count("\n") == 1
    assert not out.exists()
    assert main([*argv, "--optimizer", "cmaes"]) == 0


@pytest.mark.parametrize("foot", [10**30, 16, -2, 2.5])
def test_a_shared_best_json_with_a_hostile_foot_is_one_error_line(foot, tmp_path, capsys):
    """A best.json whose feedback names a foot that is no node of its creature (or no integer at all) is refused
    with one line naming the file, not a traceback from deep in the compile."""
    import json
    from pathlib import Path

    from crawlies.cli import main

    runs = Path(__file__).resolve().parents[1] / "benchmarks" / "gait" / "runs"
    run = runs / "quadruped-3d-natural-walk-gait-feedback-s0"
    doc = json.loads((run / "best.json").read_text())
    doc["genome"]["foot"][0] = foot
    path = tmp_path / "best.json"
    path.write_text(json.dumps(doc))
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "foot" in err and err.count("\n") == 1


def test_recording_does_not_change_a_feedback_rollout():
    """A foot loaded from the first step: the fused backend's recorded rollout (simulate, replays, renders) ends
    where its unrecorded one and the unrolled one do — frame 0 must not evaluate the controller a second time."""
    from crawlies.kernels.backends import unrolled
    from crawlies.kernels.backends.contract import new_recording

    spec = _resting_pair(0.03)  # the foot starts 2 cm into the ground
    cm = compile_model([spec], "cpu")
    control = compile_control(cm, [_program(40.0)], 0.3)
    params = sim_params(SimOptions())
    plain = fused.rollout(fused.prepare(cm), control, params, new_state(cm), 300)
    recorded = fused.rollout(fused.prepare(cm), control, params, new_state(cm), 300,
                             record=new_recording(cm, 300, 10, full=True))
    other = unrolled.rollout(unrolled.prepare(cm), control, params, new_state(cm), 300)
    assert float(plain.channel_lag.numpy()[0]) != 0.0
    for state in (recorded, other):
        np.testing.assert_array_equal(state.node_q.numpy(), plain.node_q.numpy())
        np.testing.assert_array_equal(state.channel_lag.numpy(), plain.channel_lag.numpy())


def test_a_feedback_limit_keeps_a_loaded_leg_stepping_at_the_predicted_rate():
    """With σ N capped at κ · 2π f the phase obeys dψ/dt = ω − κ ω cos ψ, whose cycle takes 2π / (ω √(1 − κ²)):
    a loaded foot that the unlimited gain holds for good completes about √(1 − κ²) · f · T cycles in T."""
    options = SimOptions()
    spec = _resting_pair(0.05)
    seconds, kappa = 6.0, 0.5
    held = _run(spec, _program(40.0), seconds, options)
    limited_program = CpgProgram((FREQUENCY,), (0.0,), (0.0,), (0.0,), feedback=(40.0,), foot=(0,),
                                 leg_phase=(0.0,), feedback_limit=kappa)
    limited = _run(spec, limited_program, seconds, options)
    omega = 2 * math.pi * FREQUENCY
    t = seconds - options.dt
    cycles_held = (omega * t - float(held.channel_lag.numpy()[0])) / (2 * math.pi)
    cycles = (omega * t - float(limited.channel_lag.numpy()[0])) / (2 * math.pi)
    assert cycles_held < 0.5  # held short of its first lift-off
    expected = math.sqrt(1 - kappa**2) * FREQUENCY * t  # 5.19 cycles
    assert abs(cycles - expected) < 0.5
    with pytest.raises(ValueError, match="feedback_limit"):
        CpgProgram((1.0,), (0.0,), (0.0,), (0.0,), feedback=(1.0,), foot=(0,), leg_phase=(0.0,), feedback_limit=1.0)
