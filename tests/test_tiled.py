"""The block-per-world (tiled) rollout agrees with the fused rollout.

It is the CUDA product path; on the CPU it runs through Warp's experimental cooperative CPU blocks,
so these tests check its logic here and on the GPU when one is present.

What is exact and what is not, on the CPU: the two layouts (split and gather) give bit-identical positions,
velocities, grips, commands, failure flags and COM peaks, so bit-identical walk, jump and loop scores; their work
differs by float32 rounding (each sums its lanes' power in its own order; measured ≤ 1e-6 relative). Against
the fused kernel, which sums forces spring by spring instead of gathering them per node, the tiled kernel agrees
to float32 summation order only: after 1 s of quadruped-3d, inchworm-2d and crab-3d under CPG, op-code and
open-loop tree controllers, up to 4.6e-5 m of fitness, 6.8e-6 m of height gain and 6.4e-5 relative work
(benchmarks/exactness.md, `python scripts/check_exactness.py`). The per-step and unrolled backends are
bit-identical to the fused kernel on the CPU (tests/test_backends.py, tests/test_unrolled.py).
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from conftest import arm_creature

from crawlies.creatures.format import load_creature
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.tasks import Task
from crawlies.optim.genomes import CpgConfig, CpgProgram, OpcodeProgram, TreeNode, TreeProgram


@pytest.fixture(autouse=True)
def cpu_blocks():
    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    yield
    wp.config.enable_cpu_blocks = old


@pytest.fixture(autouse=True, params=[False, True], ids=["gather", "split"])
def split(request, monkeypatch):
    """Every test runs with both layouts of the tiled kernel (see build_incidence)."""
    import crawlies.kernels.backends.tiled as tiled

    monkeypatch.setattr(tiled, "SPLIT", request.param)
    return request.param


def _programs(kind, spec, n, rng):
    if kind == "cpg":
        cfg = CpgConfig()
        return [CpgProgram.from_vector(rng.random(cfg.dimension(spec.channel_count)), spec.channel_count)
                for _ in range(n)]
    if kind == "opcodes":
        return [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(n)]
    # Open-loop trees (time and constants only): sensor feedback would amplify float rounding.
    return [TreeProgram(tuple(TreeNode.from_list(["sin", ["mul", float(rng.uniform(1, 9)), "time"]])
                              for _ in range(spec.channel_count))) for _ in range(n)]


@pytest.mark.parametrize("name", ["quadruped-3d", "inchworm-2d", "crab-3d"])
@pytest.mark.parametrize("kind", ["cpg", "opcodes", "trees"])
def test_tiled_matches_fused(device, name, kind):
    """Fitness, work and failure flags from the tiled kernel match the fused kernel's."""
    spec = load_creature(name)
    progs = _programs(kind, spec, 6, np.random.default_rng(0))
    fused = Evaluator(spec, Task("walk"), seconds=1.0, device=device, path="fused", threads=1).evaluate(progs)
    tiled = Evaluator(spec, Task("walk"), seconds=1.0, device=device, path="tiled").evaluate(progs)
    # Not bit for bit, even on the CPU: float32 summation order (module docstring; CPU maximum 4.6e-5 m).
    np.testing.assert_allclose(tiled.fitness, fused.fitness, atol=2e-4)
    np.testing.assert_allclose(tiled.height_gain, fused.height_gain, atol=2e-4)
    np.testing.assert_allclose(tiled.work, fused.work, rtol=1e-3, atol=1e-3)
    np.testing.assert_array_equal(tiled.failed, fused.failed)


def test_tiled_trees_on_a_ragged_batch_are_repeatable(device):
    """Random trees with sensors on batches that leave a block's last world slots empty give the same scores
    twice. The empty slots stand in for the last world; they used to run its trees too, pushing to the same
    global-memory interpreter stack as the world's own lanes, so on a GPU the scores changed from run to run
    (up to 1e-3 m in 0.05 s on an H100; scripts/sanitize_cuda.py found it)."""
    from crawlies.optim.problem import ControllerProblem

    spec = load_creature("quadruped-3d")
    ev = Evaluator(spec, Task("walk"), seconds=0.1, device=device, path="tiled")
    problem = ControllerProblem(ev, "trees")
    rng = np.random.default_rng(5)
    for count in (5, 7, 37):
        progs = [problem.decode(problem.random_genome(rng)) for _ in range(count)]
        first = ev.evaluate(progs).fitness
        for _ in range(3):
            np.testing.assert_array_equal(ev.evaluate(progs).fitness, first, err_msg=f"{count} worlds")


@pytest.mark.parametrize("name", ["quadruped-3d", "crab-3d", "worm-2d"])
def test_tiled_height_sensor_starts_from_the_state(device, name):
    """A tree branching on the sign of the height sensor at rest, where the height is a rounding error, branches
    as the fused kernel's: the tiled kernel used to start the sensor at exactly 0 instead of computing it, and
    random trees scored up to 2.4e-4 m apart from the CPU's in 0.05 s."""
    spec = load_creature(name)
    bang = TreeProgram(tuple(TreeNode.from_list(["ifpos", "height", float(s), float(-s)])
                             for s in np.resize([1.0, -1.0, 0.5], spec.channel_count)))
    fused = Evaluator(spec, Task("walk"), seconds=0.05, device=device, path="fused", threads=1).evaluate([bang] * 3)
    tiled = Evaluator(spec, Task("walk"), seconds=0.05, device=device, path="tiled").evaluate([bang] * 3)
    np.testing.assert_allclose(tiled.fitness, fused.fitness, rtol=0, atol=1e-7)
    np.testing.assert_allclose(tiled.work, fused.work, rtol=1e-5, atol=1e-9)


def test_tiled_path_on_the_cpu_needs_block_emulation(monkeypatch):
    """Without warp.config.enable_cpu_blocks the CPU runs one thread per block, which gave wrong scores
    (world 0 flagged failed, the others not moving): the evaluator refuses instead, naming the paths that work.
    With it, the path runs unsharded (two concurrent CPU tiled launches crashed the process)."""
    spec = load_creature("quadruped-3d")
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", False)
    with pytest.raises(ValueError, match=r"path 'tiled': .* needs a CUDA device .* use 'unrolled' or 'fused'"):
        Evaluator(spec, Task("walk"), device="cpu", path="tiled")
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    assert Evaluator(spec, Task("walk"), device="cpu", path="tiled", threads=2).threads == 1


def test_tiled_repeat_evaluations_are_identical(device):
    """Muscle state is reset between rollouts: evaluating twice gives the same scores."""
    spec = load_creature("quadruped-3d")
    progs = _programs("cpg", spec, 4, np.random.default_rng(1))
    ev = Evaluator(spec, Task("walk"), seconds=0.5, device=device, path="tiled")
    np.testing.assert_array_equal(ev.evaluate(progs).fitness, ev.evaluate(progs).fitness)


def test_tiled_flags_failed_worlds(device, unstable_spec):
    """A world that blows up is flagged by the tiled kernel as by the fused one."""
    spec = unstable_spec
    progs = _programs("cpg", spec, 3, np.random.default_rng(2))
    s = Evaluator(spec, Task("walk"), seconds=0.5, device=device, path="tiled").evaluate(progs)
    assert s.failed.all()


def test_tiled_mixed_population_matches_fused(device):
    """A population mixing morphologies (no shared parameters) gives the fused kernel's final state."""
    from crawlies.kernels.backends import fused as fused_backend
    from crawlies.kernels.backends.contract import new_state
    from crawlies.kernels.backends.tiled import build_incidence, rollout
    from crawlies.kernels.control import compile_control
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params

    specs = [load_creature(n) for n in ("quadruped-3d", "inchworm-2d", "crab-3d", "quadruped-3d")]
    rng = np.random.default_rng(4)
    tables = [rng.uniform(-1, 1, (10, s.channel_count)) for s in specs]
    cm = compile_model(specs, device)
    params = sim_params(SimOptions())
    fused = fused_backend.rollout(fused_backend.prepare(cm), compile_control(cm, tables, 0.5), params, new_state(cm),
                                  500)
    tm = build_incidence(cm)
    assert tm.incidence.shared_params == 0
    tiled = rollout(tm, compile_control(cm, tables, 0.5), params, new_state(cm), 500)
    np.testing.assert_allclose(tiled.node_q.numpy(), fused.node_q.numpy(), atol=1e-4)
    np.testing.assert_array_equal(tiled.claw_grip.numpy(), fused.claw_grip.numpy())


def test_tiled_opcode_slots_across_many_loops_match_fused(device):
    """Short programs loop ten times in 0.6 s: the tiled kernel's incremental slot tracking restarts every
    loop and reloads commands only when the slot changes, ending in the fused kernel's state (a longer
    rollout would drift apart by the kernels' different force summation order alone)."""
    import dataclasses

    from crawlies.kernels.backends import fused as fused_backend
    from crawlies.kernels.backends.contract import new_state
    from crawlies.kernels.backends.tiled import build_incidence, rollout
    from crawlies.kernels.control import compile_control
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params

    spec = load_creature("quadruped-2d")
    rng = np.random.default_rng(5)
    progs = []
    for _ in range(4):
        p = OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws))
        scale = 0.06 / p.period  # a 0.06 s loop
        progs.append(
            dataclasses.replace(p, ops=tuple(dataclasses.replace(o, duration=o.duration * scale) for o in p.ops))
        )
    cm = compile_model([spec] * 4, device)
    params = sim_params(SimOptions())
    fused = fused_backend.rollout(fused_backend.prepare(cm), compile_control(cm, progs, 0.6), params, new_state(cm),
                                  600)
    tiled = rollout(build_incidence(cm), compile_control(cm, progs, 0.6), params, new_state(cm), 600)
    moved = np.abs(fused.node_q.numpy() - new_state(cm).node_q.numpy()).max()
    assert moved > 0.02
    np.testing.assert_allclose(tiled.node_q.numpy(), fused.node_q.numpy(), atol=1e-4)
    np.testing.assert_array_equal(tiled.claw_grip.numpy(), fused.claw_grip.numpy())


@pytest.mark.parametrize("dims", [2, 3])
def test_tiled_angular_springs_match_fused(device, dims):
    """Passive and actuated angular springs (no built-in creature has any) give the fused kernel's motion."""
    from crawlies.kernels.backends import fused as fused_backend
    from crawlies.kernels.backends.contract import new_state
    from crawlies.kernels.backends.tiled import build_incidence, rollout
    from crawlies.kernels.control import compile_control
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params

    spec = arm_creature(dims)
    rng = np.random.default_rng(7)
    tables = [rng.uniform(-1, 1, (8, spec.channel_count)) for _ in range(3)]
    cm = compile_model([spec] * 3, device)
    params = sim_params(SimOptions())
    fused = fused_backend.rollout(fused_backend.prepare(cm), compile_control(cm, tables, 0.8), params, new_state(cm),
                                  800)
    tiled = rollout(build_incidence(cm), compile_control(cm, tables, 0.8), params, new_state(cm), 800)
    assert not fused.world_failed.numpy().any()
    moved = np.abs(fused.node_q.numpy() - new_state(cm).node_q.numpy()).max()
    assert moved > 0.02
    np.testing.assert_allclose(tiled.node_q.numpy(), fused.node_q.numpy(), atol=1e-4 * moved / 0.02)
    np.testing.assert_allclose(tiled.world_work.numpy(), fused.world_work.numpy(), rtol=1e-3, atol=1e-6)


@pytest.mark.parametrize("unstable", [False, True], ids=["stable", "unstable"])
def test_tiled_records_the_fused_kernels_frames(device, unstable, unstable_spec):
    """Recorded node positions match the fused recorder's frame for frame, a failed world's frozen frames too."""
    from crawlies.kernels.backends import fused as fused_backend
    from crawlies.kernels.backends.contract import Recording, new_recording, new_state
    from crawlies.kernels.backends.tiled import build_incidence, rollout
    from crawlies.kernels.control import compile_control
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params

    spec = unstable_spec if unstable else load_creature("inchworm-2d")
    progs = _programs("cpg", spec, 3, np.random.default_rng(5))
    cm = compile_model([spec] * 3, device)
    params = sim_params(SimOptions())
    steps, every = 400, 20
    full = new_recording(cm, steps, every, full=True)
    fused = fused_backend.rollout(fused_backend.prepare(cm), compile_control(cm, progs, 0.4), params, new_state(cm),
                                  steps, record=full)
    frames = new_recording(cm, steps, every)
    state = rollout(build_incidence(cm), compile_control(cm, progs, 0.4), params, new_state(cm), steps, record=frames)
    expected = full.node_q.numpy()
    assert state.world_failed.numpy().all() == unstable
    np.testing.assert_array_equal(state.world_failed.numpy(), fused.world_failed.numpy())
    np.testing.assert_allclose(frames.node_q.numpy(), expected, atol=1e-4)
    if not unstable:  # the frames are a motion, not the rest pose (the unstable worlds fail at once)
        assert np.abs(expected[-1] - expected[0]).max() > 1e-3
    with pytest.raises(ValueError, match="record"):
        rollout(build_incidence(cm), compile_control(cm, progs, 0.4), params, new_state(cm), steps,
                record=Recording(every, wp.zeros((3, cm.node_count), dtype=wp.vec3, device=device)))


def test_loop_scoring_on_the_tiled_kernel_matches_the_fused_one(device, split):
    """The loop-aware walk scores a batch the same whether its frames come from the tiled or the fused kernel."""
    from crawlies.kernels.loop_fitness import LoopScoringEvaluator

    spec = load_creature("quadruped-3d")
    progs = _programs("opcodes", spec, 4, np.random.default_rng(6))
    task = Task("walk", loop_weight=40.0)
    fused = LoopScoringEvaluator(spec, task, seconds=1.5, device=device, path="fused", threads=1).evaluate(progs)
    tiled = LoopScoringEvaluator(spec, task, seconds=1.5, device=device, path="tiled").evaluate(progs)
    assert np.ptp(fused.loop_mismatch) > 0
    # Neither layout is bit-identical to the fused kernel (float32 summation order; on the CPU 3.1e-5 m of loop
    # mismatch and 7.3e-4 m of fitness, the same in both layouts, which are bit-identical to each other there:
    # test_the_split_and_gather_layouts_are_bit_identical_on_the_cpu). On CUDA the split layout sums each node's
    # spring forces in lane order, a different rounding again, which 1.5 s of contacts amplify: 1.5e-4 m of loop
    # mismatch (0.1 %) on an H200, 2026-12-18.
    reordered = split and device.startswith("cuda")
    mismatch_tol = 1e-3 if reordered else 1e-4
    np.testing.assert_allclose(tiled.loop_mismatch, fused.loop_mismatch, atol=mismatch_tol)
    fitness_tol = 5e-3 + task.loop_weight * 1e-3 if reordered else 5e-3
    np.testing.assert_allclose(tiled.fitness, fused.fitness, atol=fitness_tol)


def test_the_split_and_gather_layouts_are_bit_identical_on_the_cpu(split):
    """On the CPU each layout sums a node's spring forces in its incidence list's order, so the two give the same
    final positions, velocities, muscle natural lengths, grips, anchors, commands, failure flags and COM peak bit
    for bit (every element kind: claws on the crab, angular springs on the arm), hence the same walk fitness with
    sensor-fed trees and the same loop scores; their work (lane sums in different orders) agrees to float32
    rounding."""
    if split:
        pytest.skip("compares both layouts itself; runs once, under the gather parameter")
    from crawlies.kernels.backends.contract import new_state
    from crawlies.kernels.backends.tiled import build_incidence, rollout
    from crawlies.kernels.control import compile_control
    from crawlies.kernels.loop_fitness import LoopScoringEvaluator
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params
    from crawlies.optim.problem import ControllerProblem

    exact = ("node_q", "node_qd", "spring_natural", "claw_anchor", "claw_grip", "channel_command", "world_failed",
             "world_failed_step", "world_com_max_y")
    params = sim_params(SimOptions())
    for spec in (load_creature("quadruped-3d"), load_creature("crab-3d"), arm_creature(3, claw=True)):
        for kind in ("cpg", "opcodes"):
            cm = compile_model([spec] * 4, "cpu")
            control = compile_control(cm, _programs(kind, spec, 4, np.random.default_rng(0)), 1.0)
            gather = rollout(build_incidence(cm, split=False), control, params, new_state(cm), 1000)
            both = build_incidence(cm, split=True)
            assert both.split
            spread = rollout(both, control, params, new_state(cm), 1000)
            assert np.abs(gather.node_q.numpy() - new_state(cm).node_q.numpy()).max() > 0.01
            # the muscles moved, and the gather layout hands their lengths back to the state as the split one does
            assert np.abs(gather.spring_natural.numpy() - new_state(cm).spring_natural.numpy()).max() > 0.01
            for field in exact:
                np.testing.assert_array_equal(getattr(spread, field).numpy(), getattr(gather, field).numpy(),
                                              err_msg=f"{spec.name} {kind} {field}")
            np.testing.assert_allclose(spread.world_work.numpy(), gather.world_work.numpy(), rtol=1e-5)

    import crawlies.kernels.backends.tiled as tiled

    spec = load_creature("quadruped-3d")
    walks, loops = [], []
    for layout in (False, True):
        tiled.SPLIT = layout  # the split fixture restores it
        ev = Evaluator(spec, Task("walk"), seconds=0.5, device="cpu", path="tiled")
        problem = ControllerProblem(ev, "trees")
        rng = np.random.default_rng(5)
        walks.append(ev.evaluate([problem.decode(problem.random_genome(rng)) for _ in range(6)]))
        loops.append(LoopScoringEvaluator(spec, Task("walk", loop_weight=40.0), seconds=1.5, device="cpu",
                                          path="tiled").evaluate(_programs("opcodes", spec, 4,
                                                                           np.random.default_rng(6))))
    assert np.ptp(walks[0].fitness) > 0.01
    for a, b in (walks, loops):
        np.testing.assert_array_equal(a.fitness, b.fitness)
        np.testing.assert_array_equal(a.height_gain, b.height_gain)
    np.testing.assert_array_equal(loops[0].loop_mismatch, loops[1].loop_mismatch)


def _chain(nodes: int):
    from crawlies.creatures.builder import CreatureBuilder

    b = CreatureBuilder(2, f"chain-{nodes}")
    p = [b.node((0.05 * i, 0.1 + 0.02 * (i % 2), 0.0)) for i in range(nodes)]
    for i in range(nodes - 1):
        b.bone(p[i], p[i + 1])
        if i + 2 < nodes:
            b.bone(p[i], p[i + 2])
    return b.build()


def test_tiled_layout_limits():
    """A world needs a lane per node: past a block's 1,024 lanes the kernel refuses (auto picks another path);
    with more springs than that, the split layout falls back to gathering."""
    from crawlies.kernels.backends.tiled import MAX_LANES, build_incidence, suits
    from crawlies.kernels.model import compile_model

    wide = _chain(600)  # 600 nodes, 1,197 springs
    assert wide.spring_count > MAX_LANES and suits(wide)
    tm = build_incidence(compile_model([wide], "cpu"), split=True)
    assert not tm.split and tm.stride == 1024
    huge = _chain(MAX_LANES + 1)
    assert not suits(huge)
    with pytest.raises(ValueError, match="lane per node"):
        build_incidence(compile_model([huge], "cpu"))


def test_the_automatic_layout_follows_the_measured_crossover(monkeypatch):
    """tiled.SPLIT = None picks per population: split, unless its worlds take 4 × the gather layout's lanes
    and 2.65 × as many waves of resident blocks (528 a wave on a 132-SM H100, scaled by SM count). On the
    H100 sweeps (benchmarks/sim-gpu.md) split won at 256 and 1,024 quadrupeds and at 2,176–2,640, gather at
    1,280–2,048, 3,000 and 4,096."""
    import crawlies.kernels.backends.tiled as tiled
    from crawlies.kernels.model import compile_model

    assert [tiled.waves(n, 64) for n in (528, 529, 1024, 2112, 2113)] == [1, 2, 2, 4, 5]
    assert [tiled.waves(n, 16) for n in (2112, 2113, 4096)] == [1, 2, 2]
    assert tiled.waves(1, 256) == 1 and tiled.waves(133, 256) == 2  # one 256-thread block per SM
    measured = {256: True, 1024: True, 1280: False, 1536: False, 1792: False, 2048: False,
                2176: True, 2432: True, 2640: True, 3000: False, 4096: False}
    assert {n: tiled.auto_split(n, 64, 16) for n in measured} == measured
    assert not tiled.auto_split(2112, 64, 16) and tiled.auto_split(2113, 64, 16)  # the edges of the 5-against-2
    assert tiled.auto_split(2640, 64, 16) and not tiled.auto_split(2641, 64, 16)  # band
    assert tiled.auto_split(2048, 64, 16, sm_count=264) and not tiled.auto_split(1024, 64, 16, sm_count=66)
    assert tiled.auto_split(1 << 20, 64, 32) and tiled.auto_split(1 << 20, 128, 64)  # half as wide: always split
    monkeypatch.setattr(tiled, "SPLIT", None)
    quadruped, hexapod = load_creature("quadruped-3d"), load_creature("hexapod-3d")
    picks = {(spec.name, n): tiled.build_incidence(compile_model([spec] * n, "cpu")).split
             for spec, n in ((quadruped, 256), (quadruped, 1024), (quadruped, 1280), (quadruped, 2432),
                             (hexapod, 4096))}
    assert picks == {("quadruped-3d", 256): True, ("quadruped-3d", 1024): True, ("quadruped-3d", 1280): False,
                     ("quadruped-3d", 2432): True, ("hexapod-3d", 4096): True}
    monkeypatch.setattr(tiled, "SPLIT", True)  # a fixed default still wins
    assert tiled.build_incidence(compile_model([quadruped] * 2048, "cpu")).split


def test_the_exactness_script_smoke_mode_reports_the_exact_pairs(split):
    """`python scripts/check_exactness.py --smoke` (the script behind benchmarks/exactness.md) compares every CPU
    pair and finds per-step and unrolled bit for bit with the fused kernel."""
    if split:
        pytest.skip("runs both layouts itself; runs once, under the gather parameter")
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "check_exactness.py"
    res = subprocess.run([sys.executable, str(script), "--smoke"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    cells = [[c.strip() for c in line.split("|")[1:-1]] for line in res.stdout.splitlines() if "(cpu) |" in line]
    exact = {(c[0], c[1]): c[3:5] for c in cells}  # (path, against) -> (scores, work) bit for bit
    assert exact[("per-step (cpu)", "fused (cpu)")] == ["yes", "yes"]
    assert exact[("unrolled (cpu)", "fused (cpu)")] == ["yes", "yes"]
    assert exact[("tiled-split (cpu)", "tiled-gather (cpu)")][0] == "yes"
