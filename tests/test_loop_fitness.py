"""Loop-aware walk fitness: the loop mismatch, the task option, and the evaluator that records frames for it."""

from __future__ import annotations

import numpy as np
import pytest

from crawlies.creatures.format import load_creature
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.loop_fitness import LoopScoringEvaluator, make_evaluator
from crawlies.kernels.tasks import (
    FAILED_FITNESS,
    Score,
    Task,
    add_loop_penalty,
    controller_period,
    loop_mismatch,
    score,
)
from crawlies.optim.genomes import CpgConfig, CpgProgram

FPS = 50.0


@pytest.fixture(scope="module")
def spec():
    return load_creature("quadruped-3d")


def _gait(spec, *, period: float, seconds: float = 6.0, drift: float = 0.0, seed: int = 0, amplitude: float = 0.03):
    """Times and positions of a travelling, turning gait that repeats every ``period`` (``drift``: it does not)."""
    t = np.arange(round(seconds * FPS) + 1) / FPS
    rng = np.random.default_rng(seed)
    shape = rng.normal(0.0, amplitude, spec.rest_positions.shape)
    phase = 2.0 * np.pi * t / period * (1.0 + drift * t)
    body = spec.rest_positions[None] + np.sin(phase)[:, None, None] * shape
    c, s = np.cos(0.2 * t), np.sin(0.2 * t)
    rot = np.zeros((len(t), 3, 3))
    rot[:, 0, 0], rot[:, 0, 2], rot[:, 1, 1], rot[:, 2, 0], rot[:, 2, 2] = c, s, 1.0, -s, c
    com = spec.rest_com
    positions = np.einsum("fik,fnk->fni", rot, body - com) + com
    positions[..., 0] += 0.3 * t[:, None]
    return t, positions


def test_loop_mismatch_is_zero_for_a_gait_locked_to_its_period(spec):
    """A gait repeating every controller period (not a whole number of frames) has ~0 mismatch; wrong periods don't."""
    t, p = _gait(spec, period=0.777)
    assert loop_mismatch(spec, t, p, 0.777, window=2.0) < 1e-3 * spec.body_length
    assert loop_mismatch(spec, t, p, 0.777 * 1.37, window=2.0) > 1e-2 * spec.body_length
    t, p = _gait(spec, period=0.8)  # 40 frames: the frame-lag search (no period) finds it too
    assert loop_mismatch(spec, t, p, None, window=2.0) < 1e-9


def test_loop_mismatch_is_large_for_motion_that_does_not_repeat(spec):
    """A gait whose frequency drifts does not repeat; a period too long for the rollout counts as no repeat."""
    t, p = _gait(spec, period=0.8, drift=0.1)
    assert loop_mismatch(spec, t, p, 0.8, window=2.0) > 1e-2 * spec.body_length
    t, p = _gait(spec, period=0.8)
    assert loop_mismatch(spec, t, p, 4.5, window=2.0) > 1e-2 * spec.body_length  # 4.5 s + 2 s > 6 s


def test_loop_mismatch_adds_the_missing_motion_of_a_near_still_gait(spec):
    """A perfectly periodic gait that spreads less than the margin over the exporter's floor is charged
    √2 × the missing spread (linear in it); one that moves enough is not."""
    from crawlies.creatures.bodyframe import BodyFacts, body_pose, root_motion
    from crawlies.creatures.loop import MIN_MOTION
    from crawlies.kernels.tasks import LOOP_MOTION_MARGIN

    facts = BodyFacts(spec.masses, spec.rest_positions, spec.dims == 2, spec.body_length)
    floor = LOOP_MOTION_MARGIN * MIN_MOTION * spec.body_length
    charged = []
    for amplitude in (2e-4, 5e-4, 0.03):
        t, p = _gait(spec, period=0.8, amplitude=amplitude)
        late = body_pose(p, *root_motion(p, facts))[-round(2.0 * FPS) - 1 :]
        spread = np.sqrt(((late - late.mean(axis=0)) ** 2).sum(axis=-1).mean())
        charged.append((spread, loop_mismatch(spec, t, p, 0.8, window=2.0)))
    (s1, m1), (s2, m2), (s3, m3) = charged
    assert s1 < s2 < floor < s3
    assert m3 < 1e-6  # moves enough: nothing added
    np.testing.assert_allclose([m1, m2], np.sqrt(2.0) * (floor - np.array([s1, s2])), rtol=1e-3, atol=1e-7)


def test_controller_period_of_programs():
    """CPG programs have 1 / their shared frequency as period; op-code programs the sum of their slots."""
    config = CpgConfig()
    program = CpgProgram.from_vector(np.full(config.dimension(4), 0.5), 4, config)
    assert controller_period(program) == pytest.approx(1.0 / program.frequency[0])
    assert controller_period(object()) is None


def test_task_loop_weight_is_validated_and_round_trips():
    """loop_weight must be >= 0 and walk only; plain tasks keep their old dict form, loop tasks round-trip."""
    with pytest.raises(ValueError, match="loop_weight"):
        Task("walk", loop_weight=-1.0)
    with pytest.raises(ValueError, match="walk tasks only"):
        Task("jump", loop_weight=5.0)
    with pytest.raises(ValueError, match="loop_window"):
        Task("walk", loop_weight=5.0, loop_window=0.0)
    assert "loop_weight" not in Task("walk").to_dict()
    task = Task("walk", loop_weight=20.0, loop_window=1.5)
    assert Task.from_dict(task.to_dict()) == task and task.scores_loops and not Task("walk").scores_loops


def test_add_loop_penalty_subtracts_the_weighted_mismatch():
    """fitness = distance − loop_weight × mismatch; failed worlds stay failed."""
    spec = load_creature("quadruped-2d")
    task = Task("walk", loop_weight=10.0)
    final_com = np.array([[1.0, 0.2, 0.0], [2.0, 0.2, 0.0]]) + np.array([spec.rest_com[0], 0.0, 0.0])
    base = score(task, spec, final_com, np.array([0.3, 0.3]), np.ones(2), np.array([False, True]))
    out = add_loop_penalty(task, base, np.array([0.05, 0.0]))
    assert isinstance(out, Score)
    np.testing.assert_allclose(out.fitness[0], 1.0 - 10.0 * 0.05)
    assert out.fitness[1] == FAILED_FITNESS and out.failed[1]
    np.testing.assert_array_equal(out.loop_mismatch, [0.05, 0.0])
    with pytest.raises(ValueError, match="loop_weight > 0"):
        add_loop_penalty(Task("walk"), base, np.zeros(2))


def _random_cpg(spec, count: int, *, seed: int) -> list[CpgProgram]:
    config = CpgConfig()
    rng = np.random.default_rng(seed)
    return [CpgProgram.from_vector(rng.random(config.dimension(spec.channel_count)), spec.channel_count, config)
            for _ in range(count)]


def test_loop_scoring_evaluator_adds_the_penalty_to_the_plain_distance():
    """Recording frames leaves the physics alone: same distances as a plain evaluation, minus the weighted mismatch."""
    spec = load_creature("quadruped-2d")
    programs = _random_cpg(spec, 3, seed=3)
    programs.append(programs[0])  # the same program twice scores the same
    task = Task("walk", loop_weight=20.0, loop_window=1.0)
    loop_eval = make_evaluator(spec, task, seconds=3.0, device="cpu", threads=1)
    assert isinstance(loop_eval, LoopScoringEvaluator)
    assert type(make_evaluator(spec, Task("walk"), seconds=3.0, device="cpu")) is Evaluator
    plain = Evaluator(spec, Task("walk"), seconds=3.0, device="cpu", threads=1, path="fused").evaluate(programs)
    scored = loop_eval.evaluate(programs)
    np.testing.assert_array_equal(scored.distance, plain.distance)
    assert np.all(scored.loop_mismatch > 0)
    np.testing.assert_allclose(scored.fitness, plain.distance - 20.0 * scored.loop_mismatch, rtol=1e-12)
    assert scored.fitness[3] == scored.fitness[0]
    traj, again = loop_eval.replay(programs[1])
    t = traj.times[:: loop_eval.record_every // 10]
    expected = loop_mismatch(
        spec, t, traj.positions[:: loop_eval.record_every // 10], controller_period(programs[1]), window=1.0
    )
    assert again.loop_mismatch[0] == pytest.approx(expected, rel=1e-9)
    with pytest.raises(ValueError, match="loop_weight > 0"):
        LoopScoringEvaluator(spec, Task("walk"), device="cpu")


def test_evolve_with_a_loop_task_replays_its_fitness(tmp_path):
    """A run evolved with loop_weight stores the task and replay reproduces its fitness exactly (CPU)."""
    from crawlies import evolve, replay

    run = tmp_path / "run"
    result = evolve(
        "quadruped-2d",
        task={"name": "walk", "loop_weight": 20.0},
        controller="cpg",
        population=4,
        generations=1,
        seconds=2.0,
        device="cpu",
        out=run,
    )
    again = replay(run)
    assert again.matches and again.fitness == result.fitness
    recorded = replay(run, record=True)  # the caption and plot title name the loop-aware task
    assert recorded.trajectory.metadata["task"] == "walk (loop weight 20)" == Task.from_dict(
        {"name": "walk", "loop_weight": 20.0}).label
    assert Task("jump").label == "jump"
    assert again.score.loop_mismatch is not None
    assert again.fitness == pytest.approx(again.score.distance[0] - 20.0 * again.score.loop_mismatch[0])


def test_loop_scoring_larger_than_free_memory_is_refused_before_anything_is_simulated(monkeypatch, capsys, tmp_path):
    """The loop evaluator records every world's poses: a batch whose frames cannot fit in the memory left
    gets a clear error (the CLI's one line) before it is simulated, not the OOM killer mid-run."""
    import crawlies.kernels.backends.contract as rollout_mod
    from crawlies.cli import main
    from crawlies.kernels.backends.contract import RECORDING_HOST_COPIES

    spec = load_creature("quadruped-2d")
    programs = _random_cpg(spec, 4, seed=5)
    loop_eval = make_evaluator(spec, Task("walk", loop_weight=1.0, loop_window=1.0), seconds=1.0, device="cpu",
                               threads=2)
    frames = loop_eval.steps // loop_eval.record_every + 1
    assert loop_eval.frame_count == frames
    need = frames * 4 * spec.node_count * 12 * RECORDING_HOST_COPIES  # every shard's float32 vec3 poses
    simulated = []
    monkeypatch.setattr(loop_eval, "_run", lambda part: simulated.append(part))
    monkeypatch.setattr(rollout_mod, "available_host_memory", lambda: need - 1)
    with pytest.raises(ValueError, match=rf"loop scoring: {frames} frames of 4 world\(s\) of {spec.node_count} "
                                         r"nodes need .* free memory; .*--loop-weight 0"):
        loop_eval.evaluate(programs)
    assert simulated == []
    monkeypatch.undo()
    monkeypatch.setattr(rollout_mod, "available_host_memory", lambda: need + 1)
    assert np.all(np.isfinite(loop_eval.evaluate(programs).fitness))
    monkeypatch.setattr(rollout_mod, "available_host_memory", lambda: 10**6)
    argv = ["evolve", "--creature", "worm-2d", "--loop-weight", "1", "--seconds", "100", "--population", "4",
            "--generations", "0", "--quiet", "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "loop scoring:" in err and "--loop-weight 0" in err
    assert not (tmp_path / "run" / "best.json").exists()


def test_loop_mismatch_is_the_rms_pose_mismatch_at_the_period_lag():
    """The loop term is the RMS over frames and nodes of |b(t) − b(t − period)| (catches loop-mismatch-rms-to-mean):
    a planar gait that repeats except for one node rising steadily, with room for one period before the window,
    scores exactly the RMS of the body-frame mismatches computed here, which is √N × their mean."""
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.tasks import loop_mismatch

    spec = load_creature("quadruped-2d")
    fps, period, window = 50.0, 0.8, 2.0
    t = np.arange(151) / fps  # 3 s: 1 s before the 2 s window, room for a lag of one period only
    shape = np.random.default_rng(0).normal(0.0, 0.03, spec.rest_positions.shape) * np.array([1.0, 1.0, 0.0])
    p = spec.rest_positions[None] + np.sin(2.0 * np.pi * t / period)[:, None, None] * shape
    p[..., 0] += 0.3 * t[:, None]  # travels forward
    p[:, 0, 1] += 0.02 * t  # node 0 rises 0.016 m per period: the only mismatch
    w = spec.masses / spec.masses.sum()
    b = p - np.einsum("n,fnk->fk", w, p)[:, None, :] * np.array([1.0, 0.0, 1.0])  # planar: no yaw
    lag = round(period * fps)
    mismatch = np.linalg.norm(b[-101:] - b[-101 - lag : -lag], axis=-1)  # the window's 101 frames
    rms = float(np.sqrt((mismatch**2).mean()))
    assert rms > 3.0 * mismatch.mean()
    assert loop_mismatch(spec, t, p, period, window=window) == pytest.approx(rms, rel=1e-9)
