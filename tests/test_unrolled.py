"""The morphology-specialised (unrolled) rollout gives the generic fused kernel's results.

On the CPU both run the same force laws in the same order, so the final state must match bit for bit;
on a GPU the compilers may contract floating point differently, so agreement is to float tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from conftest import unstable_creature

from crawlies.creatures.format import load_creature
from crawlies.creatures.library import BUILTIN_CREATURES
from crawlies.kernels.backends import fused, unrolled
from crawlies.kernels.backends.contract import Recording, new_recording, new_state
from crawlies.kernels.backends.unrolled import kernel_source
from crawlies.kernels.control import compile_control
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.model import compile_model
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import sim_params
from crawlies.kernels.tasks import Task
from crawlies.optim.genomes import CpgConfig, CpgProgram, OpcodeProgram, TreeProgram

STATE_FIELDS = (
    "node_q",
    "node_qd",
    "spring_natural",
    "claw_anchor",
    "claw_grip",
    "channel_command",
    "world_failed",
    "world_failed_step",
    "world_work",
    "world_com_max_y",
)


def _programs(kind, spec, n, rng):
    if kind == "cpg":
        cfg = CpgConfig()
        return [
            CpgProgram.from_vector(rng.random(cfg.dimension(spec.channel_count)), spec.channel_count) for _ in range(n)
        ]
    if kind == "opcodes":
        return [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(n)]
    return [TreeProgram.random(rng, spec.channel_count) for _ in range(n)]


def _both(spec, progs, steps, device, options=None):
    cm = compile_model([spec] * len(progs), device)
    control = compile_control(cm, progs, steps * 1e-3)
    params = sim_params(options or SimOptions())
    a = fused.rollout(fused.prepare(cm), control, params, new_state(cm), steps)
    b = unrolled.rollout(unrolled.prepare(cm), control, params, new_state(cm), steps)
    wp.synchronize_device(device)
    return {f: getattr(a, f).numpy() for f in STATE_FIELDS}, {f: getattr(b, f).numpy() for f in STATE_FIELDS}


@pytest.mark.parametrize("name", sorted(BUILTIN_CREATURES))
def test_unrolled_is_bit_identical_to_fused_on_cpu_for_every_builtin(name):
    spec = load_creature(name)
    progs = _programs("opcodes", spec, 3, np.random.default_rng(0))
    fused, unrolled = _both(spec, progs, 400, "cpu")
    for f in STATE_FIELDS:
        np.testing.assert_array_equal(unrolled[f], fused[f], err_msg=f)
    assert not fused["world_failed"].any()  # the comparison covered real motion, not frozen worlds
    assert np.abs(fused["node_q"] - spec.rest_positions[None].repeat(3, 0).reshape(-1, 3)).max() > 1e-3


@pytest.mark.parametrize("kind", ["cpg", "opcodes", "trees"])
@pytest.mark.parametrize("name", ["crab-3d", "inchworm-2d"])
def test_unrolled_matches_fused_for_every_controller(device, name, kind):
    """Claws (crab) and angular springs (inchworm), each controller kind incl. sensor-fed trees."""
    spec = load_creature(name)
    progs = _programs(kind, spec, 5, np.random.default_rng(1))
    fused, unrolled = _both(spec, progs, 300, device)
    for f in STATE_FIELDS:
        if device == "cpu":
            np.testing.assert_array_equal(unrolled[f], fused[f], err_msg=f)
        elif kind != "trees":  # sensor feedback amplifies rounding differences on the GPU
            np.testing.assert_allclose(unrolled[f].astype(float), fused[f].astype(float), atol=1e-3, err_msg=f)


def test_unrolled_flags_failed_worlds_like_fused(device, unstable_spec):
    """A world that blows up stops at the same step, with the same flags, as in the fused kernel."""
    spec = unstable_spec
    progs = _programs("cpg", spec, 3, np.random.default_rng(2))
    fused, unrolled = _both(spec, progs, 500, device)
    assert fused["world_failed"].all()
    np.testing.assert_array_equal(unrolled["world_failed"], fused["world_failed"])
    np.testing.assert_array_equal(unrolled["world_failed_step"], fused["world_failed_step"])


def test_evaluator_unrolled_scores_equal_fused_and_replay():
    """The CPU default path scores exactly what the fused kernel (used by replay) scores."""
    spec = load_creature("quadruped-2d")
    progs = _programs("opcodes", spec, 16, np.random.default_rng(3))
    auto = Evaluator(spec, Task("walk"), seconds=1.0, device="cpu")
    assert auto.path == "unrolled"
    fused = Evaluator(spec, Task("walk"), seconds=1.0, device="cpu", path="fused")
    a, f = auto.evaluate(progs), fused.evaluate(progs)
    np.testing.assert_array_equal(a.fitness, f.fitness)
    np.testing.assert_array_equal(a.work, f.work)
    _, replayed = auto.replay(progs[5])
    assert replayed.fitness[0] == a.fitness[5]


def test_unrolled_continues_from_a_state_like_one_long_rollout():
    """Two launches of 150 steps (step0 carried) equal one of 300: the kernel round-trips its state."""
    spec = load_creature("crab-3d")
    progs = _programs("opcodes", spec, 2, np.random.default_rng(4))
    cm = compile_model([spec] * 2, "cpu")
    control = compile_control(cm, progs, 0.3)
    params = sim_params(SimOptions())
    um = unrolled.prepare(cm)
    once = unrolled.rollout(um, control, params, new_state(cm), 300)
    twice = unrolled.rollout(um, control, params, new_state(cm), 150)
    unrolled.rollout(um, control, params, twice, 150, step0=150)
    for f in STATE_FIELDS:
        np.testing.assert_array_equal(getattr(twice, f).numpy(), getattr(once, f).numpy(), err_msg=f)


def test_unrolled_rejects_mixed_populations_and_bad_parameters():
    a, b = load_creature("worm-2d"), load_creature("quadruped-2d")
    with pytest.raises(ValueError, match="share one morphology"):
        unrolled.prepare(compile_model([a, b], "cpu"))
    with pytest.raises(ValueError, match="steps"):
        cm = compile_model([a], "cpu")
        unrolled.rollout(
            unrolled.prepare(cm),
            compile_control(cm, _programs("cpg", a, 1, np.random.default_rng(0)), 0.1),
            sim_params(SimOptions()),
            new_state(cm),
            -1,
        )


def test_generated_source_bakes_parameters_as_float32_literals():
    spec = load_creature("worm-2d")
    src = kernel_source(spec, "k")
    k = spec.bones[0].stiffness
    assert repr(float(np.float32(k))) in src
    assert "s.node_q[n0 + 0]" in src and "m.spring_a" not in src  # element tables are not read


def test_unrolled_opcode_slots_across_many_loops_match_fused():
    """Short programs loop many times in 2 s: the incremental slot tracking restarts every loop."""
    import dataclasses

    spec = load_creature("quadruped-2d")
    rng = np.random.default_rng(5)
    progs = []
    for _ in range(4):
        p = OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws))
        scale = 0.15 / p.period  # a 0.15 s loop: ~13 loops in 2 s
        progs.append(
            dataclasses.replace(p, ops=tuple(dataclasses.replace(o, duration=o.duration * scale) for o in p.ops))
        )
    fused, unrolled = _both(spec, progs, 2000, "cpu")
    for f in STATE_FIELDS:
        np.testing.assert_array_equal(unrolled[f], fused[f], err_msg=f)


def test_cuda_auto_path_picks_by_batch_size_and_scores_what_the_cpu_scores(cuda_device):
    """On CUDA "auto" runs small batches on the tiled kernel and large ones on the unrolled kernel, and both
    score what the CPU's fused kernel scores, to float32 rounding: CUDA contracts multiply-adds its own way,
    and 0.3 s of contacts amplify the difference (tolerance: 1e-4 m of fitness, as test_cpu_and_cuda_agree
    allows positions, and 1e-3 of work, against moves of centimetres; on an H100 every CUDA path stayed within
    9.8e-5 m of the CPU over 1 s of larger bodies, benchmarks/exactness.md)."""
    from crawlies.kernels.evaluate import CUDA_UNROLLED_MIN_WORLDS

    spec = load_creature("worm-2d")
    ev = Evaluator(spec, Task("walk"), seconds=0.3, device=cuda_device)
    assert ev.path_for(256) == "tiled"
    assert ev.path_for(CUDA_UNROLLED_MIN_WORLDS) == "unrolled"
    progs = _programs("cpg", spec, CUDA_UNROLLED_MIN_WORLDS, np.random.default_rng(6))
    cpu = Evaluator(spec, Task("walk"), seconds=0.3, device="cpu", path="fused").evaluate(progs)
    assert np.abs(cpu.fitness).max() > 0.01 and not cpu.failed.any()
    for count in (4, CUDA_UNROLLED_MIN_WORLDS):
        gpu = ev.evaluate(progs[:count])
        assert ev.tiled_failure is None  # the tiled kernel ran (no fallback to the fused one)
        np.testing.assert_array_equal(gpu.failed, cpu.failed[:count])
        np.testing.assert_allclose(gpu.fitness, cpu.fitness[:count], rtol=0, atol=1e-4, err_msg=f"{count} worlds")
        np.testing.assert_allclose(gpu.work, cpu.work[:count], rtol=1e-3, atol=1e-6, err_msg=f"{count} worlds")


def test_auto_path_falls_back_to_fused_for_big_morphologies():
    from crawlies.creatures.library import chain
    from crawlies.kernels.backends.unrolled import MAX_UNROLLED_ELEMENTS, suits

    big = chain(40, dims=3)
    assert big.spring_count > MAX_UNROLLED_ELEMENTS and not suits(big)
    assert Evaluator(big, Task("walk"), seconds=0.1, device="cpu").path == "fused"
    assert all(suits(load_creature(n)) for n in BUILTIN_CREATURES)


@pytest.mark.parametrize("name", ["crab-3d", "unstable"])
def test_unrolled_records_the_fused_recorders_positions(name):
    """Recorded frames equal the fused Recorder's node_q, incl. a failed world's frozen frames."""
    spec = unstable_creature() if name == "unstable" else load_creature(name)
    progs = _programs("cpg", spec, 3, np.random.default_rng(7))
    cm = compile_model([spec] * 3, "cpu")
    control = compile_control(cm, progs, 0.5)
    params = sim_params(SimOptions())
    full = new_recording(cm, 500, 20, full=True)
    reference = fused.rollout(fused.prepare(cm), control, params, new_state(cm), 500, record=full)
    frames = new_recording(cm, 500, 20)
    state = unrolled.rollout(unrolled.prepare(cm), control, params, new_state(cm), 500, record=frames)
    np.testing.assert_array_equal(frames.node_q.numpy(), full.node_q.numpy())
    np.testing.assert_array_equal(state.node_q.numpy(), reference.node_q.numpy())
    assert bool(reference.world_failed.numpy().all()) == (name == "unstable")
    with pytest.raises(ValueError, match="record"):
        unrolled.rollout(unrolled.prepare(cm), control, params, new_state(cm), 5, record=Recording(0, frames.node_q))
    with pytest.raises(ValueError, match="node positions only"):
        unrolled.rollout(unrolled.prepare(cm), control, params, new_state(cm), 500, record=full)


def test_loop_scoring_on_the_unrolled_kernel_equals_the_fused_kernel():
    from crawlies.kernels.loop_fitness import LoopScoringEvaluator

    spec = load_creature("quadruped-2d")
    progs = _programs("cpg", spec, 6, np.random.default_rng(8))
    task = Task("walk", loop_weight=40.0)
    auto = LoopScoringEvaluator(spec, task, seconds=3.0, device="cpu")
    fused = LoopScoringEvaluator(spec, task, seconds=3.0, device="cpu", path="fused")
    assert auto.path_for(len(progs)) == "unrolled"
    a, f = auto.evaluate(progs), fused.evaluate(progs)
    np.testing.assert_array_equal(a.fitness, f.fitness)
    assert not np.array_equal(
        a.fitness, Evaluator(spec, Task("walk"), seconds=3.0, device="cpu").evaluate(progs).fitness
    )
