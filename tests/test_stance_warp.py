"""The CPG's phase warp and the gait controller's stance share: a stride clock that runs slowly through stance and
quickly through swing. The device's commands equal the NumPy law, a zero warp is the plain sine bit for bit, the
warp keeps the period and has the slope the formula says, the gait genome places it at one point of each leg's
stride, and files, configs and the gradient path treat it as they should."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import warp as wp
from test_contact_feedback import backend_like_fused

from crawlies.creatures.format import load_creature
from crawlies.kernels.backends import fused
from crawlies.kernels.backends.contract import new_state
from crawlies.kernels.control import compile_control
from crawlies.kernels.model import compile_model
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import sim_params
from crawlies.kernels.simulate import simulate
from crawlies.optim.genomes import CpgProgram, program_from_dict, program_to_dict
from crawlies.optim.genomes.gait import GaitConfig, gait_layout

DT = SimOptions().dt


def _warped_programs(spec, count: int, seed: int = 4):
    layout = gait_layout(spec, GaitConfig(stance_warp=True))
    rng = np.random.default_rng(seed)
    return layout, [layout.program(rng.random(layout.dimension)) for _ in range(count)]


def test_the_device_commands_are_the_numpy_law(device):
    """Every recorded muscle command of a warped gait program equals CpgProgram.commands_at (float64 NumPy)
    at the step's control time, to float32 rounding."""
    spec = load_creature("quadruped-3d")
    _, programs = _warped_programs(spec, 3)
    assert all(max(p.warp) > 0.05 for p in programs)
    trajs = simulate([spec] * 3, controls=programs, seconds=1.5, record_every=1, device=device)
    n = spec.actuator_count
    for program, traj in zip(programs, trajs, strict=True):
        times = (np.arange(1, traj.frame_count) - 1) * DT
        expected = np.array([program.commands_at(t)[:n] for t in times])
        np.testing.assert_allclose(traj.muscle_command[1:], expected, atol=2e-4)


def test_a_zero_warp_is_the_plain_sine_bit_for_bit():
    """The same program with every warp strength 0 moves the body exactly as the program without a warp."""
    spec = load_creature("quadruped-3d")
    _, (program,) = _warped_programs(spec, 1)
    zero = CpgProgram(program.frequency, program.amplitude, program.phase, program.offset,
                      warp=(0.0,) * len(program.warp), warp_phase=program.warp_phase)
    plain = CpgProgram(program.frequency, program.amplitude, program.phase, program.offset)
    cm = compile_model([spec], "cpu")
    params, steps = sim_params(SimOptions()), 800
    a = fused.rollout(fused.prepare(cm), compile_control(cm, [zero], 1.0), params, new_state(cm), steps)
    b = fused.rollout(fused.prepare(cm), compile_control(cm, [plain], 1.0), params, new_state(cm), steps)
    np.testing.assert_array_equal(a.node_q.numpy(), b.node_q.numpy())
    moved = fused.rollout(fused.prepare(cm), compile_control(cm, [program], 1.0), params, new_state(cm), steps)
    assert np.abs(moved.node_q.numpy() - b.node_q.numpy()).max() > 1e-3  # and a real warp changes the motion


@pytest.mark.parametrize("name", ["per-step", "unrolled", "tiled"])
def test_every_backend_runs_the_warp_like_fused(name, device, monkeypatch):
    """On the CPU bit for bit (per-step, unrolled); to summation-order tolerance where the blocks are emulated
    (tiled) and on CUDA."""
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    spec = load_creature("hexapod-3d")
    _, programs = _warped_programs(spec, 3, seed=5)
    backend_like_fused(name, device, [spec] * 3, programs, ("node_q", "world_work"))


def test_the_warp_keeps_the_period_and_slows_the_clock_by_one_minus_k():
    """θ' = θ − k sin(θ − ω): one channel's command repeats every 1/f, and the warped phase advances (1 − k) times
    as fast at θ = ω and (1 + k) times half a cycle later (central differences of the command u = sin θ', whose
    slope there is cos θ' · dθ'/dt with θ' = θ)."""
    f, k, omega = 1.5, 0.6, 0.3
    prog = CpgProgram((f,), (1.0,), (0.0,), (0.0,), warp=(k,), warp_phase=(omega,))
    ts = np.linspace(0.0, 2.0, 401)
    u = np.array([prog.commands_at(t)[0] for t in ts])
    np.testing.assert_allclose(u, [prog.commands_at(t + 1.0 / f)[0] for t in ts], atol=1e-12)
    h = 1e-6
    for theta, rate in ((omega, 1.0 - k), (omega + math.pi, 1.0 + k)):
        t = theta / (2 * math.pi * f)  # θ = 2π f t; the warped phase there is θ itself (sin 0 = 0)
        du = (prog.commands_at(t + h)[0] - prog.commands_at(t - h)[0]) / (2 * h)
        assert du / math.cos(theta) / (2 * math.pi * f) == pytest.approx(rate, abs=1e-5)


def test_the_gait_genome_places_the_warp_at_one_point_of_each_legs_stride():
    """Two more genes; the strength is ``max_warp`` × its gene on every leg channel (0 outside the legs); each
    channel's warp centre minus its phase is one value per leg, so the slow half falls at the same point of
    every muscle's stroke of that leg, and moving a leg's phase moves that point with it; without the option
    the genome is what it was."""
    spec = load_creature("hexapod-3d")
    plain = gait_layout(spec, GaitConfig())
    layout = gait_layout(spec, GaitConfig(stance_warp=True, max_warp=0.7))
    assert layout.dimension == plain.dimension + 2 and layout.names[-2:] == ("stance share", "stance centre")
    x = np.random.default_rng(6).random(layout.dimension)
    program = layout.program(x)
    in_legs = {j for leg in layout.legs for j in leg.muscles}
    for j in range(spec.channel_count):
        assert program.warp[j] == pytest.approx(0.7 * x[layout.names.index("stance share")] if j in in_legs else 0.0)
    for leg in layout.legs:
        lead = [program.phase[j] - program.warp_phase[j] for j in leg.muscles]
        np.testing.assert_allclose(lead, lead[0], atol=1e-12)
    k = layout.names.index("leg 0 phase")
    y = x.copy()
    y[k] = min(1.0, x[k] + 0.1)
    moved = layout.program(y)
    j = layout.legs[0].muscles[0]
    assert moved.phase[j] != program.phase[j] and moved.warp_phase[j] == program.warp_phase[j]
    assert not plain.program(x[: plain.dimension]).has_warp


def test_a_warped_program_round_trips_and_bad_warps_are_refused():
    """best.json carries the warp; a plain program's file has no warp keys; |k| >= 1 (a clock that runs backwards)
    is refused by the file loader and by the compile."""
    spec = load_creature("quadruped-3d")
    _, (program,) = _warped_programs(spec, 1)
    doc = json.loads(json.dumps(program_to_dict(program)))
    assert program_from_dict(doc) == program
    plain = CpgProgram(program.frequency, program.amplitude, program.phase, program.offset)
    assert "warp" not in program_to_dict(plain)
    doc["warp"][0] = 1.0
    with pytest.raises(ValueError, match="warp"):
        program_from_dict(doc)
    cm = compile_model([spec], "cpu")

    class Hostile:  # a program object that skipped CpgProgram's own check
        kind = "cpg"
        frequency, amplitude, phase, offset = program.frequency, program.amplitude, program.phase, program.offset
        warp, warp_phase = (1.5,) * spec.channel_count, program.warp_phase

    with pytest.raises(ValueError, match="warp"):
        compile_control(cm, [Hostile()], 1.0)


def test_the_gradient_path_refuses_a_warp():
    from crawlies.kernels.gradient.simulator import DiffSimulator
    from crawlies.kernels.tasks import Task

    spec = load_creature("quadruped-3d")
    _, (program,) = _warped_programs(spec, 1)
    sim = DiffSimulator(spec, Task("walk"), seconds=0.05, device="cpu")
    with pytest.raises(ValueError, match="phase warp has no adjoint"):
        sim.gradient([program])


def test_the_resolved_config_records_the_warp_only_when_it_is_on(capsys):
    """With the option the resolved config has the warp; without it no warp keys, so older runs' digests stay as
    they were. (A gradient optimizer with the warp is refused: tests/test_contact_feedback.py.)"""
    import tomllib

    from crawlies.cli import main

    argv = ["evolve", "--creature", "quadruped-3d", "--controller", "gait", "--optimizer", "cmaes", "--dry-run"]
    assert main(argv) == 0
    assert "stance_warp" not in tomllib.loads(capsys.readouterr().out)["gait"]
    sections = {"gait": {"stance_warp": True}}
    from crawlies.evolve import check_config

    gait = tomllib.loads(check_config("quadruped-3d", controller="gait", optimizer="cmaes",
                                      sections=sections).to_toml())["gait"]
    assert gait["stance_warp"] is True and gait["max_warp"] == 0.8
