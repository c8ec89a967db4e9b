"""Batch evaluation: sharding, batch independence, failure scoring, tasks."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from crawlies.creatures import CreatureBuilder
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.tasks import FAILED_FITNESS, TASK_NAMES, Task
from crawlies.optim.genomes import CpgConfig, CpgProgram


def _walker():
    b = CreatureBuilder(2, "walker")
    r = 0.03
    feet = [b.node((0.0, r)), b.node((0.4, r))]
    hip = [b.node((0.05, 0.25)), b.node((0.35, 0.25))]
    b.bone(hip[0], hip[1])
    for f, h in zip(feet, hip, strict=True):
        b.bone(f, h)
    b.muscle(feet[0], hip[1], stiffness=1500.0)
    b.muscle(feet[1], hip[0], stiffness=1500.0)
    return b.build()


def _programs(spec, n, seed=0):
    rng = np.random.default_rng(seed)
    cfg = CpgConfig()
    return [CpgProgram.from_vector(rng.random(cfg.dimension(spec.channel_count)), spec.channel_count) for _ in range(n)]


def test_threads_give_identical_fitness():
    """Sharding a CPU batch over two threads gives bit-identical scores to one thread."""
    spec = _walker()
    progs = _programs(spec, 40)
    one = Evaluator(spec, Task("walk"), seconds=1.0, device="cpu", threads=1).evaluate(progs)
    two = Evaluator(spec, Task("walk"), seconds=1.0, device="cpu", threads=2).evaluate(progs)
    np.testing.assert_array_equal(one.fitness, two.fitness)


def test_fitness_independent_of_batch_composition():
    """A program scores the same alone and inside a larger batch (worlds never interact)."""
    spec = _walker()
    progs = _programs(spec, 17, seed=1)
    ev = Evaluator(spec, Task("walk"), seconds=1.0, device="cpu")
    batch = ev.evaluate(progs).fitness
    alone = ev.evaluate([progs[5]]).fitness
    assert batch[5] == alone[0]


@pytest.mark.parametrize("task", TASK_NAMES)
def test_every_task_scores_finite(task):
    """Every task gives finite fitness for live worlds and reports body lengths and work."""
    spec = _walker()
    s = Evaluator(spec, Task(task), seconds=1.0, device="cpu").evaluate(_programs(spec, 6))
    assert np.all(np.isfinite(s.fitness)) and not s.failed.any()
    np.testing.assert_allclose(s.body_lengths, s.distance / spec.body_length)
    assert np.all(s.work > 0)


def test_failed_world_scores_penalty_never_best(unstable_spec):
    """A world that blows up is flagged and scores FAILED_FITNESS, below every live world."""
    spec = unstable_spec
    s = Evaluator(spec, Task("walk"), seconds=0.5, device="cpu").evaluate(_programs(spec, 3))
    assert s.failed.all() and np.all(s.fitness == FAILED_FITNESS)


def test_walk_distance_matches_replayed_trajectory():
    """The evaluator's distance equals the COM displacement of the recorded replay."""
    spec = _walker()
    prog = _programs(spec, 1, seed=3)[0]
    ev = Evaluator(spec, Task("walk"), seconds=1.0, device="cpu")
    traj, s = ev.replay(prog, record_every=1)
    com = traj.com
    assert s.distance[0] == pytest.approx(com[-1, 0] - spec.rest_com[0], abs=1e-5)


def test_climb_task_builds_a_step_in_front():
    """The climb task simulates on a step terrain placed ahead of the creature."""
    spec = _walker()
    opts = Task("climb", step_height=0.05).sim_options(spec, Evaluator(spec, Task()).options)
    assert opts.terrain.kind == "step" and opts.terrain.height == 0.05
    assert opts.terrain.position > spec.rest_positions[:, 0].max()


def test_reach_scores_a_world_that_ends_where_it_started_exactly_zero(monkeypatch):
    """Reach fitness is the distance to the target closed: exactly 0 for a COM that ends at rest, and the
    closed distance for one that ends on the target, for targets in every direction. Both lengths are
    summed the same way, so a BLAS whose ``dot`` rounds otherwise cannot change it: here one that rounds
    every single-vector ``np.linalg.norm`` up by an ulp (this machine's rounds like the reduction)."""
    from crawlies.kernels.tasks import score

    exact = np.linalg.norm

    def other_blas(x, ord=None, axis=None, keepdims=False):
        value = exact(x, ord=ord, axis=axis, keepdims=keepdims)
        return np.nextafter(value, np.inf) if axis is None and np.ndim(x) == 1 else value

    monkeypatch.setattr(np.linalg, "norm", other_blas)
    spec = _walker()
    rest = spec.rest_com
    offsets = np.random.default_rng(3).normal(scale=0.7, size=(200, 3))
    zero, ones, false = np.zeros(2), np.ones(2), np.zeros(2, dtype=bool)
    for offset in offsets:
        target = tuple(rest + offset)
        s = score(Task("reach", target=target), spec, np.stack([rest, np.array(target)]), zero, ones, false)
        assert s.fitness[0] == 0.0
        assert s.fitness[1] == pytest.approx(float(np.sqrt(np.sum(offset * offset))), rel=1e-15)


@pytest.mark.parametrize("loop_weight", [0.0, 5.0], ids=["walk", "walk-loop"])
def test_a_robust_task_scores_the_median_of_a_genome_and_its_nudged_copies(loop_weight):
    """With ``robust_copies`` K, a genome's fitness is the median of the plain task's fitness over the genome
    and K copies nudged with the robust seed (loop penalty included); every other metric is the genome's
    own, and each genome costs 1 + K simulated worlds."""
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.loop_fitness import make_evaluator
    from crawlies.kernels.tasks import ROBUST_SEED
    from crawlies.optim.genomes import PERTURB_SEED, OpcodeConfig, OpcodeProgram, perturbed_copies

    spec = load_creature("quadruped-2d")
    k, sigma = 4, 0.05
    plain = make_evaluator(spec, Task("walk", loop_weight=loop_weight), seconds=1.5, device="cpu")
    robust = make_evaluator(spec, Task("walk", loop_weight=loop_weight, robust_copies=k, robust_sigma=sigma),
                            seconds=1.5, device="cpu")
    rng = np.random.default_rng(5)
    programs = [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws), OpcodeConfig()) for _ in range(4)]
    got = robust.evaluate(programs)
    assert robust.rollouts == len(programs) * (k + 1)
    own = plain.evaluate(programs)
    for i, p in enumerate(programs):
        copies = plain.evaluate([p, *perturbed_copies(p, k, sigma, seed=ROBUST_SEED)]).fitness
        assert got.fitness[i] == np.median(copies)
        assert np.unique(copies).size > 1  # the nudges change the outcome, so the median is not the genome's own
    for name in ("distance", "body_lengths", "height_gain", "work", "failed"):
        np.testing.assert_array_equal(getattr(got, name), getattr(own, name))
    if loop_weight:
        np.testing.assert_array_equal(got.loop_mismatch, own.loop_mismatch)
    # Evolution's nudges are not the robustness probe's, which would re-score the copies evolution saw.
    a, b = perturbed_copies(programs[0], 1, sigma, seed=ROBUST_SEED), perturbed_copies(programs[0], 1, sigma)
    assert ROBUST_SEED != PERTURB_SEED and a != b


def test_robust_task_fields_are_checked_and_written_only_when_used():
    plain = Task("walk")
    assert "robust_copies" not in plain.to_dict() and plain.label == "walk"
    robust = Task("walk", robust_copies=8, robust_sigma=0.01)
    assert Task.from_dict(robust.to_dict()) == robust
    assert Task.parse("walk:robust_copies=8:robust_sigma=0.01") == robust and Task.parse("jump") == Task("jump")
    assert Task.parse("walk:loop_weight=40") == Task("walk", loop_weight=40.0)
    for bad in ("walk:robust_copies=2.5", "walk:target=1", "walk:loop_weight", "walk:bogus=1", "hop"):
        with pytest.raises(ValueError):
            Task.parse(bad)
    assert robust.label == "walk (median of 9 nudged by 0.01)"
    assert Task("walk", loop_weight=40.0, robust_copies=2).label == "walk (loop weight 40, median of 3 nudged by 0.001)"
    for bad in (dict(robust_copies=-1), dict(robust_copies=65), dict(robust_copies=2.0), dict(robust_copies=True),
                dict(robust_sigma=0.0), dict(robust_sigma=float("nan")), dict(robust_sigma=-1e-3)):
        with pytest.raises(ValueError, match=r"task\.robust_"):
            Task("walk", **bad)


@pytest.mark.parametrize("loop", [False, True], ids=["walk", "walk-loop"])
def test_auto_falls_back_to_fused_when_the_tiled_kernel_fails(monkeypatch, caplog, loop):
    """CUDA "auto" runs small batches on the tiled kernel; if that kernel fails on its first launch (say, it
    does not compile for this GPU) the batch and the rest of the run go to the fused kernel, with a warning.
    A failure after the tiled kernel has run, or with the tiled path asked for explicitly, still raises."""
    import crawlies.kernels.backends.tiled as tiled
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.loop_fitness import make_evaluator

    spec = load_creature("inchworm-2d")
    task = Task("walk", loop_weight=10.0) if loop else Task("walk")
    progs = _programs(spec, 4)
    calls = []

    def broken(*args, **kwargs):
        calls.append(1)
        raise RuntimeError("nvrtc: cannot compile")

    def cuda_auto(**kw):  # CUDA's "auto" resolution, on the CPU (there "auto" is resolved to unrolled at once)
        ev = make_evaluator(spec, task, seconds=0.5, device="cpu", threads=1, **kw)
        ev.path = "auto"
        return ev

    fused = make_evaluator(spec, task, seconds=0.5, device="cpu", path="fused", threads=1).evaluate(progs)
    monkeypatch.setattr(tiled, "rollout", broken)
    ev = cuda_auto()
    assert ev.path_for(len(progs)) == "tiled"
    with caplog.at_level("WARNING", logger="crawlies.kernels.evaluate"):
        first = ev.evaluate(progs)
    assert "nvrtc: cannot compile" in caplog.text and ev.tiled_failure is not None
    assert ev.path_for(len(progs)) == "fused"
    second = ev.evaluate(progs[:3])
    assert len(calls) == 1  # not tried again
    np.testing.assert_array_equal(first.fitness, fused.fitness)
    np.testing.assert_array_equal(second.fitness, fused.fitness[:3])

    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)  # the tiled kernel's blocks on the CPU
    explicit = make_evaluator(spec, task, seconds=0.5, device="cpu", path="tiled", threads=1)
    with pytest.raises(RuntimeError, match="nvrtc"):
        explicit.evaluate(progs)

    monkeypatch.undo()
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    works_then_fails = cuda_auto()
    works_then_fails.evaluate(progs)  # the tiled kernel runs for this batch size ...
    monkeypatch.setattr(tiled, "rollout", broken)
    with pytest.raises(RuntimeError, match="nvrtc"):  # ... so a later failure is a real error
        works_then_fails.evaluate(progs)
