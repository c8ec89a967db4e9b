"""Differentiable rollouts: same trajectory as the forward path, gradients against central finite differences,
checkpointing, truncation, smoothing and failure handling."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from crawlies.creatures.library import builtin_creature
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.gradient.simulator import DiffSimulator, GradientSettings, fitness_adjoint
from crawlies.kernels.opcode_compile import opcode_tables
from crawlies.kernels.options import SimOptions
from crawlies.kernels.simulate import simulate
from crawlies.kernels.tasks import TASK_NAMES, Task, score
from crawlies.optim.genomes import (
    OP_CLOSE,
    OP_CONTRACT,
    OP_EXTEND,
    OP_NOTHING,
    OP_OPEN,
    OP_WAVE_CONTRACT,
    OP_WAVE_EXTEND,
    WAVE_KINDS,
    CpgConfig,
    CpgProgram,
    Op,
    OpcodeConfig,
    OpcodeProgram,
    opcode_table_sources,
)

#: float32 rollouts of ≤ 100 steps: taped gradients agree with central differences to a few percent.
FD_RTOL = 0.05
FIELDS = ("frequency", "amplitude", "phase", "offset")


@pytest.fixture(scope="module")
def biped():
    return builtin_creature("biped-2d")


@pytest.fixture(scope="module")
def inchworm():
    return builtin_creature("inchworm-2d")


def _cpg(spec, seed: int = 1, *, offset: float = 0.0) -> CpgProgram:
    rng = np.random.default_rng(seed)
    c = spec.channel_count
    # Amplitude + |offset| < 1 keeps commands off the clamp, where the gradient is zero.
    return CpgProgram(tuple(rng.uniform(1.0, 2.0, c)), tuple(rng.uniform(0.2, 0.4, c)), tuple(rng.uniform(0, 6, c)),
                      tuple(offset + rng.uniform(-0.2, 0.2, c)))


def _opcodes(spec, seed: int = 2, *, waves: bool = True) -> OpcodeProgram:
    """4-6 short slots; with ``waves`` the default alphabet (wave op-codes included), else single-channel ops."""
    config = OpcodeConfig(min_ops=4, max_ops=6, min_duration=0.03, max_duration=0.05,
                          wave_weight=OpcodeConfig().wave_weight if waves else 0.0)
    return OpcodeProgram.random(np.random.default_rng(seed), spec.actuator_count, len(spec.claws), config)


def _opcode_central_differences(sim: DiffSimulator, programs: list[OpcodeProgram], h: float) -> list[np.ndarray]:
    """Per program, d fitness / d ``parameters()`` from one batched rollout of ± h probes."""
    loose = OpcodeConfig(min_duration=1e-3, max_duration=10.0)
    probes = [prog.with_parameters(prog.parameters() + s * h * e, loose) for prog in programs
              for e in np.eye(prog.parameters().size) for s in (1, -1)]
    f = sim.rollout(probes).score.fitness
    out, row = [], 0
    for prog in programs:
        d = prog.parameters().size
        pairs = f[row : row + 2 * d].reshape(d, 2)
        out.append((pairs[:, 0] - pairs[:, 1]) / (2 * h))
        row += 2 * d
    return out


def _cpg_central_differences(sim: DiffSimulator, program: CpgProgram, h: float = 1e-3) -> np.ndarray:
    """d fitness / d (frequency, amplitude, phase, offset), shape (4, C), from one batched rollout."""
    c = len(program.amplitude)
    probes = []
    for name in FIELDS:
        for ch in range(c):
            for sign in (1.0, -1.0):
                v = np.array(getattr(program, name))
                v[ch] += sign * h
                probes.append(replace(program, **{name: tuple(v)}))
    f = sim.rollout(probes).score.fitness.reshape(4, c, 2)
    return (f[..., 0] - f[..., 1]) / (2 * h)


def _relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# -- host-side pieces ------------------------------------------------------------------------------------
def test_fitness_adjoint_matches_finite_differences_for_every_task(biped):
    """fitness_adjoint is the derivative of tasks.score w.r.t. final COM, peak height and work, for every task."""
    rng = np.random.default_rng(0)
    final_com = biped.rest_com + rng.normal(0, 0.05, (4, 3))
    com_max, work, failed = biped.rest_com[1] + rng.uniform(0, 0.1, 4), rng.uniform(0.6, 3.0, 4), np.zeros(4, bool)
    h = 1e-6
    for name in TASK_NAMES:
        task = Task(name)
        d_com, d_max, d_work = fitness_adjoint(task, biped, final_com, com_max, work, failed)

        def f(c, m, w, task=task):
            return score(task, biped, c, m, w, failed).fitness

        for axis in range(3):
            e = np.zeros(3)
            e[axis] = h
            np.testing.assert_allclose(d_com[:, axis], (f(final_com + e, com_max, work) - f(final_com - e, com_max,
                                       work)) / (2 * h), atol=1e-6, err_msg=f"{name} com[{axis}]")
        fd_max = (f(final_com, com_max + h, work) - f(final_com, com_max - h, work)) / (2 * h)
        fd_work = (f(final_com, com_max, work + h) - f(final_com, com_max, work - h)) / (2 * h)
        np.testing.assert_allclose(d_max, fd_max, atol=1e-6, err_msg=f"{name} peak height")
        np.testing.assert_allclose(d_work, fd_work, atol=1e-6, err_msg=f"{name} work")


def test_opcode_table_sources_rebuild_the_forward_tables():
    """sign · magnitude[source] + constant reproduces opcode_tables for contract/extend/close/open/nothing ops."""
    prog = OpcodeProgram((Op(OP_CONTRACT, 1, 0.3, 0.1), Op(OP_CLOSE, 0, 1.0, 0.2), Op(OP_EXTEND, 0, 0.7, 0.1),
                          Op(OP_NOTHING, 0, 0.5, 0.1), Op(OP_EXTEND, 1, 0.9, 0.3), Op(OP_OPEN, 0, 0.2, 0.1)))
    source, sign, constant = opcode_table_sources(prog, 2, 1)
    magnitudes = np.array([op.magnitude for op in prog.ops])
    rebuilt = np.where(source >= 0, sign * magnitudes[np.maximum(source, 0)], 0.0) + constant
    np.testing.assert_array_equal(rebuilt, np.stack(opcode_tables(prog, 2, 1)))


def _wave_programs(actuators: int, claws: int) -> list[OpcodeProgram]:
    """Hand-written wave programs (shifted, negatively shifted, antagonist writes, overwrites of single ops and
    of each other, wrap-around) and random ones of the wave-heavy alphabet."""
    hand = [
        # A 3-member wave (shift 1, hold 2) overwritten at slot 1 by a single op on its second member, and a
        # whole-group extend wave (shift 0) that a later contract wave (shift -1, hold 3) partly overwrites.
        OpcodeProgram((Op(OP_WAVE_CONTRACT, 0, 0.3, 0.1, 1, 3, 1, 2), Op(OP_EXTEND, 1, 0.6, 0.1),
                       Op(OP_WAVE_EXTEND, 0, 0.8, 0.1, 2, 2, 0, 0), Op(OP_CLOSE, 0, 1.0, 0.1),
                       Op(OP_WAVE_CONTRACT, 3, 0.45, 0.1, 1, 4, -1, 3), Op(OP_NOTHING, 0, 0.5, 0.1))),
        # Holds longer than the program (applied modulo its length), a shift of 2, one-member waves.
        OpcodeProgram((Op(OP_WAVE_EXTEND, 1, 0.7, 0.1, 3, 2, 2, 7), Op(OP_WAVE_CONTRACT, 2, 0.2, 0.1, 1, 1, 0, 4),
                       Op(OP_OPEN, 0, 1.0, 0.1))),
    ]
    rng = np.random.default_rng(5)
    config = OpcodeConfig(min_ops=2, max_ops=9, wave_weight=4.0, max_hold=9)
    return hand + [OpcodeProgram.random(rng, actuators, claws, config) for _ in range(40)]


def test_opcode_table_sources_are_the_magnitude_jacobian_with_wave_ops():
    """With wave op-codes, sign · magnitude[source] + constant rebuilds opcode_tables, and d table / d magnitude_j
    (central differences; the tables are linear in the magnitudes) is sign where source == j."""
    actuators, claws, h = 6, 2, 0.05
    programs = _wave_programs(actuators, claws)
    assert sum(op.kind in WAVE_KINDS and op.hold > 0 and op.shift != 0 for p in programs for op in p.ops) > 10
    for p, prog in enumerate(programs):
        prog.validate(actuators, claws, OpcodeConfig(min_ops=2, max_ops=9, max_hold=9))
        # Distinct magnitudes away from the [0, 1] clip, so each entry's source is identifiable.
        x = prog.parameters().reshape(-1, 2)
        x[:, 0] = np.linspace(0.2, 0.8, len(prog.ops))
        prog = prog.with_parameters(x.ravel())
        source, sign, constant = opcode_table_sources(prog, actuators, claws)
        magnitudes = x[:, 0]
        rebuilt = np.where(source >= 0, sign * magnitudes[np.maximum(source, 0)], 0.0) + constant
        np.testing.assert_allclose(rebuilt, np.stack(opcode_tables(prog, actuators, claws)), rtol=0, atol=1e-12,
                                   err_msg=f"program {p}")
        for j in range(len(prog.ops)):
            e = np.zeros_like(x)
            e[j, 0] = h
            up = np.stack(opcode_tables(prog.with_parameters((x + e).ravel()), actuators, claws))
            down = np.stack(opcode_tables(prog.with_parameters((x - e).ravel()), actuators, claws))
            np.testing.assert_allclose((up - down) / (2 * h), np.where(source == j, sign, 0.0), rtol=0, atol=1e-9,
                                       err_msg=f"program {p}, op {j}")


# -- forward agreement -----------------------------------------------------------------------------------
def test_diff_path_follows_the_fused_trajectory_for_cpg(device, biped):
    """Per-step positions of the differentiable path equal simulate()'s (fused kernel) for CPG controllers."""
    progs = [_cpg(biped, s) for s in range(3)]
    sim = DiffSimulator(biped, Task("walk"), seconds=0.3, device=device)
    diff = sim.rollout(progs, keep_positions=True)
    fused = np.stack([t.positions for t in simulate([biped] * 3, controls=progs, seconds=0.3, device=device)])
    np.testing.assert_allclose(diff.positions, fused, rtol=0, atol=1e-5)
    evaluated = Evaluator(biped, Task("walk"), seconds=0.3, device=device, threads=1).evaluate(progs)
    np.testing.assert_allclose(diff.score.fitness, evaluated.fitness, rtol=0, atol=1e-5)


def test_diff_path_with_hard_slots_follows_the_fused_trajectory_for_opcodes(inchworm):
    """With temperature 0, op-code programs (claws included) give the fused path's positions and fitness."""
    rng = np.random.default_rng(3)
    progs = [OpcodeProgram.random(rng, inchworm.actuator_count, len(inchworm.claws)) for _ in range(3)]
    sim = DiffSimulator(inchworm, Task("walk"), seconds=0.5, device="cpu", settings=GradientSettings(temperature=0.0))
    diff = sim.rollout(progs, keep_positions=True)
    fused = np.stack([t.positions for t in simulate([inchworm] * 3, controls=progs, seconds=0.5, device="cpu")])
    # Same arithmetic; only the compiler's FMA contraction may differ between the two modules.
    np.testing.assert_allclose(diff.positions, fused, rtol=0, atol=1e-5)
    evaluated = Evaluator(inchworm, Task("walk"), seconds=0.5, device="cpu", threads=1).evaluate(progs)
    np.testing.assert_allclose(diff.score.fitness, evaluated.fitness, rtol=0, atol=1e-5)


# -- gradients against central differences ---------------------------------------------------------------
@pytest.mark.parametrize("task", TASK_NAMES)
def test_cpg_gradient_matches_central_differences(biped, task):
    """d fitness / d CPG amplitude, phase, frequency and offset match central differences over 0.1 s, every task."""
    spec = builtin_creature("jumper-2d") if task == "jump" else biped
    prog = _cpg(spec, offset=0.5 if task == "jump" else 0.0)  # the jumper must rise above rest to have a peak
    sim = DiffSimulator(spec, Task(task), seconds=0.1, device="cpu")
    grad = sim.gradient([prog]).gradients[0]
    fd = _cpg_central_differences(sim, prog)
    assert np.linalg.norm(fd) > 0
    for row, name in enumerate(FIELDS):
        assert _relative_error(grad[row], fd[row]) < FD_RTOL, f"{task}: {name}: {grad[row]} vs {fd[row]}"


@pytest.mark.parametrize("waves", [False, True], ids=["single-ops", "wave-ops"])
def test_opcode_gradient_matches_central_differences(biped, waves):
    """d fitness / d op-code magnitudes and durations (smooth slot boundaries) match central differences, for
    single-channel programs and for programs with wave op-codes (shifted waves with antagonist writes)."""
    # No claws here (a claw grips when its command crosses 0: an event whose timing has no gradient), and
    # smoothed contact: shifting a slot shifts touchdowns, across which hard-contact differences are rough.
    prog = _opcodes(biped, waves=waves)
    if waves:
        assert any(op.kind in WAVE_KINDS and op.shift != 0 and op.hold > 0 for op in prog.ops)
    sim = DiffSimulator(biped, Task("walk"), seconds=0.15, device="cpu",
                        settings=GradientSettings(temperature=0.01, contact_smoothing=3e-3))
    grad = sim.gradient([prog]).gradients[0]
    # A wave op switches several muscles at one slot start, so the fitness curves faster in the durations
    # (touchdowns move): their differences need the smaller step (at 1e-3 they are off by ~15 % here).
    fd = _opcode_central_differences(sim, [prog], h=1e-4 if waves else 1e-3)[0]
    for start, name in ((0, "magnitude"), (1, "duration")):
        assert np.linalg.norm(fd[start::2]) > 0, name
        assert _relative_error(grad[start::2], fd[start::2]) < FD_RTOL, f"{name}: {grad[start::2]} vs {fd[start::2]}"


def test_wave_opcode_magnitude_gradients_match_central_differences(biped):
    """d fitness / d magnitude matches central differences for six random wave-op programs (one batch): every
    wave op is credited with the entries it writes, in its own slot and in the slots its shift and hold reach."""
    programs = [_opcodes(biped, seed) for seed in range(6)]
    assert all(any(op.kind in WAVE_KINDS for op in prog.ops) for prog in programs)
    sim = DiffSimulator(biped, Task("walk"), seconds=0.15, device="cpu",
                        settings=GradientSettings(temperature=0.01, contact_smoothing=3e-3))
    grads = sim.gradient(programs).gradients
    fds = _opcode_central_differences(sim, programs, h=1e-3)
    for seed, (prog, grad, fd) in enumerate(zip(programs, grads, fds, strict=True)):
        waves = [j for j, op in enumerate(prog.ops) if op.kind in WAVE_KINDS]
        assert np.linalg.norm(fd[0::2][waves]) > 0, f"seed {seed}"
        assert _relative_error(grad[0::2], fd[0::2]) < FD_RTOL, f"seed {seed}: {grad[0::2]} vs {fd[0::2]}"


def test_smoothed_contact_gradient_matches_its_own_central_differences(biped):
    """With softplus contact the gradient is that of the smoothed rollout's fitness (central differences)."""
    prog = _cpg(biped)
    sim = DiffSimulator(biped, Task("walk"), seconds=0.1, device="cpu",
                        settings=GradientSettings(contact_smoothing=2e-3))
    grad = sim.gradient([prog]).gradients[0]
    assert _relative_error(grad, _cpg_central_differences(sim, prog)) < FD_RTOL


# -- checkpointing, engines, truncation ------------------------------------------------------------------
def test_checkpointed_gradient_equals_single_segment(inchworm):
    """Recomputing 17-step segments from checkpoints gives the single-segment gradient; the tape engine agrees."""
    progs = [_opcodes(inchworm, s) for s in range(3)]
    settings = GradientSettings(temperature=0.01)
    kwargs = {"seconds": 0.2, "device": "cpu"}
    whole = DiffSimulator(inchworm, Task("walk"), settings=settings, **kwargs).gradient(progs)
    segmented = DiffSimulator(inchworm, Task("walk"), settings=replace(settings, checkpoint_steps=17),
                              **kwargs).gradient(progs)
    taped = DiffSimulator(inchworm, Task("walk"), settings=replace(settings, checkpoint_steps=50), engine="tape",
                          **kwargs).gradient(progs)
    for a, b, c in zip(whole.gradients, segmented.gradients, taped.gradients, strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(c, a, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(whole.score.fitness, segmented.score.fitness, rtol=0, atol=1e-7)


@pytest.mark.parametrize("kind", ["cpg", "opcodes"])
def test_graphs_replay_the_launch_by_launch_gradient(device, inchworm, kind):
    """Captured graphs (CUDA graphs on the GPU) give the launch-by-launch engine's gradients and scores
    bit for bit on the CPU, also for a second batch of the same layout replayed through the first batch's
    graphs, after a batch of another layout, and back again. On a GPU the atomic adds that sum forces and
    adjoints do so in no fixed order, so two runs of the same engine already differ in the last bits (an
    H100, 2026-12-22: up to 6e-7 relative, graphs or not): there they agree to float32 round-off."""
    make = _cpg if kind == "cpg" else _opcodes
    a = [make(inchworm, s) for s in range(3)]
    b = [make(inchworm, s) for s in range(3, 6)] if kind == "cpg" else [
        p.with_parameters(p.parameters() * 0.9, OpcodeConfig(min_duration=1e-3)) for p in a]
    other = [make(inchworm, 7)]
    kwargs = {"seconds": 0.2, "device": device, "settings": GradientSettings(temperature=0.01, checkpoint_steps=17)}
    graphed = DiffSimulator(inchworm, Task("walk"), graphs=True, **kwargs)
    plain = DiffSimulator(inchworm, Task("walk"), graphs=False, **kwargs)
    assert DiffSimulator(inchworm, Task("walk"), **kwargs).graphs == device.startswith("cuda")  # the default
    def same(x, y):
        if device == "cpu":
            np.testing.assert_array_equal(x, y)
        else:
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-5 * float(np.abs(y).max()))

    for batch in (a, b, other, a):
        got, want = graphed.gradient(batch), plain.gradient(batch)
        for g, w in zip(got.gradients, want.gradients, strict=True):
            same(g, w)
        same(got.score.fitness, want.score.fitness)
        same(graphed.rollout(batch).score.fitness, want.score.fitness)
    assert not np.array_equal(graphed.gradient(a).gradients[0], graphed.gradient(b).gradients[0])
    layouts = {(launches.b.cm.world_count, launches.b.segment_steps, key[1])
               for key, (_, _, launches) in graphed._held.items()}
    assert layouts == {(3, 17, True), (1, 17, True), (3, 17, False), (1, 17, False)}
    launches = next(iter(graphed._held.values()))[2]
    assert launches.graphs and all(key[0] in ("forward", "backward") for key in launches.graphs)


def test_failed_graph_capture_falls_back_to_launches(inchworm, monkeypatch):
    """Where capture fails (an old driver, say), the same launches run one by one, with a warning."""
    from crawlies.kernels.gradient import engines as diff_launch

    class Refuse:
        def __init__(self, *args, **kwargs):
            pass

        def __enter__(self):
            raise RuntimeError("capture not supported")

        def __exit__(self, *exc):
            return False

    progs = [_cpg(inchworm, s) for s in range(2)]
    kwargs = {"seconds": 0.05, "device": "cpu"}
    want = DiffSimulator(inchworm, Task("walk"), graphs=False, **kwargs).gradient(progs)
    monkeypatch.setattr(diff_launch.wp, "ScopedCapture", Refuse)
    sim = DiffSimulator(inchworm, Task("walk"), graphs=True, **kwargs)
    with pytest.warns(RuntimeWarning, match="graph capture failed"):
        got = sim.gradient(progs)
    for g, w in zip(got.gradients, want.gradients, strict=True):
        np.testing.assert_array_equal(g, w)


def test_graphs_keep_a_bounded_number_of_layouts(inchworm):
    """Only the most recent HELD_LAYOUTS batch layouts keep their launches and graphs."""
    from crawlies.kernels.gradient.simulator import HELD_LAYOUTS

    sim = DiffSimulator(inchworm, Task("walk"), seconds=0.02, device="cpu", graphs=True)
    assert sim.graphs and not DiffSimulator(inchworm, Task("walk"), device="cpu").graphs  # CPU default: off
    for n in range(1, HELD_LAYOUTS + 3):
        sim.gradient([_cpg(inchworm, s) for s in range(n)])
    assert [launches.b.cm.world_count for _, _, launches in sim._held.values()] == list(range(3, HELD_LAYOUTS + 3))
    assert not DiffSimulator(inchworm, Task("walk"), engine="tape").graphs


@pytest.mark.parametrize("graphs", [False, True], ids=["launches", "graphs"])
@pytest.mark.parametrize("kind", ["cpg", "opcodes"])
def test_cpu_shards_give_the_single_thread_results_bit_for_bit(inchworm, kind, graphs, monkeypatch):
    """A batch split over 2 or 3 CPU threads gives one thread's gradients, scores and positions exactly, also
    replaying graphs (captured one shard at a time, then replayed in parallel)."""
    from crawlies.kernels.gradient import simulator as diff

    monkeypatch.setattr(diff, "MIN_SHARD_WORLDS", 8)
    monkeypatch.setattr(diff, "MIN_SHARD_WORLDS_GRAPHS", 8)
    make = _cpg if kind == "cpg" else _opcodes
    progs = [make(inchworm, s) for s in range(24)]
    settings = GradientSettings(temperature=0.01, checkpoint_steps=17)
    kwargs = {"seconds": 0.1, "device": "cpu", "settings": settings}
    one = DiffSimulator(inchworm, Task("walk"), threads=1, graphs=False, **kwargs)
    want, want_traj = one.gradient(progs), one.rollout(progs, keep_positions=True)
    for threads in (2, 3):
        sim = DiffSimulator(inchworm, Task("walk"), threads=threads, graphs=graphs, **kwargs)
        for _ in range(2 if graphs else 1):  # with graphs: the capturing call, then a parallel replay
            got, traj = sim.gradient(progs), sim.rollout(progs, keep_positions=True)
            assert len({key[2] for key in sim._buffers}) == threads  # the batch really was split
            for g, w in zip(got.gradients, want.gradients, strict=True):
                np.testing.assert_array_equal(g, w)
            np.testing.assert_array_equal(got.score.fitness, want.score.fitness)
            np.testing.assert_array_equal(got.valid, want.valid)
            np.testing.assert_array_equal(traj.positions, want_traj.positions)
        if graphs:
            assert all(launches.graphs for _, _, launches in sim._held.values())  # no capture fell back
    with pytest.raises(ValueError, match="threads"):
        DiffSimulator(inchworm, Task("walk"), threads=0)


def test_small_cpu_batches_stay_on_one_thread(inchworm):
    """Below MIN_SHARD_WORLDS worlds per shard the batch is not split (two shards would be slower)."""
    from crawlies.kernels.gradient.simulator import MIN_SHARD_WORLDS

    sim = DiffSimulator(inchworm, Task("walk"), seconds=0.01, device="cpu", threads=2)
    sim.gradient([_cpg(inchworm, s) for s in range(2 * MIN_SHARD_WORLDS - 1)])
    assert {key[2] for key in sim._buffers} == {0}


def test_window_as_long_as_the_horizon_is_the_exact_gradient(biped):
    """Truncated backpropagation with one window is the exact gradient; shorter windows differ but stay finite."""
    prog = [_cpg(biped)]
    exact = DiffSimulator(biped, Task("walk"), seconds=0.2, device="cpu").gradient(prog).gradients[0]
    one = DiffSimulator(biped, Task("walk"), seconds=0.2, device="cpu",
                        settings=GradientSettings(window_seconds=0.2)).gradient(prog).gradients[0]
    short = DiffSimulator(biped, Task("walk"), seconds=0.2, device="cpu",
                          settings=GradientSettings(window_seconds=0.05)).gradient(prog).gradients[0]
    np.testing.assert_allclose(one, exact, rtol=1e-6, atol=1e-12)
    assert np.all(np.isfinite(short)) and not np.allclose(short, exact)


@pytest.mark.slow
def test_full_horizon_gradient_is_finite(biped):
    """The exact 10 s gradient (checkpointed) is finite for CPG and op-code controllers."""
    for progs, settings in (([_cpg(biped, s) for s in range(2)], GradientSettings()),
                            ([_opcodes(biped, s) for s in range(2)], GradientSettings(temperature=0.02))):
        sim = DiffSimulator(biped, Task("walk"), seconds=10.0, device="cpu", settings=replace(settings,
                            checkpoint_steps=1000))
        result = sim.gradient(progs)
        assert result.valid.all()
        assert all(np.all(np.isfinite(g)) and np.linalg.norm(g) > 0 for g in result.gradients)


def test_failed_world_has_zero_gradient_and_does_not_poison_the_batch(biped):
    """A world that leaves the speed bound is flagged invalid with a zero gradient; its neighbour is unaffected."""
    wild = CpgProgram(*(tuple([v] * biped.channel_count) for v in (3.0, 1.0, 0.0, 0.0)))
    calm = _cpg(biped)
    sim = DiffSimulator(biped, Task("walk"), options=SimOptions(max_speed=0.05), seconds=0.2, device="cpu")
    result = sim.gradient([wild, calm])
    alone = DiffSimulator(biped, Task("walk"), options=SimOptions(max_speed=0.05), seconds=0.2,
                          device="cpu").gradient([calm])
    assert result.score.failed[0] and not result.valid[0]
    assert np.all(result.gradients[0] == 0)
    np.testing.assert_allclose(result.gradients[1], alone.gradients[0], rtol=1e-6, atol=1e-12)


def test_bench_script_smoke_mode(tmp_path):
    """scripts/bench_diff.py --smoke runs end to end and writes its report."""
    script = Path(__file__).resolve().parents[1] / "scripts" / "bench_diff.py"
    out = tmp_path / "diff.md"
    subprocess.run([sys.executable, str(script), "--smoke", "--out", str(out)], check=True, timeout=120,
                   capture_output=True)
    assert "backward" in out.read_text()


def test_cpg_unit_box_gradient_layout():
    """The unit-box gradient maps a shared frequency, amplitudes, phases (×2π) and offsets (×2) in order."""
    from crawlies.optim.genomes import cpg_vector_gradient

    config = CpgConfig(min_frequency=0.5, max_frequency=3.0)
    g = np.arange(12.0).reshape(4, 3)
    v = cpg_vector_gradient(g, config)
    np.testing.assert_allclose(v, np.concatenate([[g[0].sum() * 2.5], g[1], g[2] * 2 * np.pi, g[3] * 2.0]))
