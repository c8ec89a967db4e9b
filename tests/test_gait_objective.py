"""Natural-gait objectives: the evaluator's scores equal the NumPy gait analysis of the same rollouts, the hinges
do what their formula says, and tasks that cannot apply are refused in one line."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from crawlies.creatures.format import load_creature
from crawlies.creatures.gait import gait_report
from crawlies.creatures.gait_batch import GaitTerms, gait_terms
from crawlies.creatures.limbs import find_legs
from crawlies.creatures.trajectory import Trajectory
from crawlies.kernels.gait_objective import SLIP_CAP, GaitObjective, gait_fitness, gait_penalties
from crawlies.kernels.loop_fitness import make_evaluator
from crawlies.kernels.tasks import Task
from crawlies.optim.genomes import gait_layout

SECONDS = 2.0


def _programs(spec, count, seed=0):
    layout = gait_layout(spec)
    rng = np.random.default_rng(seed)
    return [layout.program(rng.random(layout.dimension)) for _ in range(count)]


def _terms_from_report(traj: Trajectory, feet, stride: float | None = None) -> GaitTerms:
    """The batch's terms from gait_report of one replay; the jitter against ``stride`` [Hz] (the controller's) by
    the report's own formula (the report measures it against the footfalls' stride)."""
    from crawlies.creatures.gait import jitter

    r = gait_report(traj, feet=feet)
    dt = traj.times[1] - traj.times[0]
    shaking = jitter(np.gradient(traj.positions, dt, axis=0), traj.creature.masses, dt, stride) if stride else None
    one = lambda v: np.array([0.0 if v is None else v])  # noqa: E731 - the report's None is the batch's 0 in 2D
    duty = np.array([[f.duty_factor for f in sorted(r.feet, key=lambda f: list(feet).index(f.node))]])
    com = r.series.com
    velocity = np.gradient(_smoothed(com, traj), traj.times[1] - traj.times[0], axis=0)
    backward = np.array([np.mean(np.einsum("fk,fk->f", velocity, r.series.heading) < 0)])
    return GaitTerms(one(r.forward_distance), one(r.lateral_drift), one(r.mean_speed), one(r.heading_error_deg),
                     one(r.net_yaw_deg), one(r.tilt_mean_deg),
                     np.array([np.nan if r.stance_slip is None else r.stance_slip]),
                     one(r.foot_contact_share), one(r.foot_down_share), duty, backward,
                     np.array([np.nan if shaking is None else shaking]))


def _smoothed(com, traj):
    from crawlies.creatures.gait import MOTION_WINDOW, smooth

    dt = traj.times[1] - traj.times[0]
    return smooth(com, 2 * round(MOTION_WINDOW / (2.0 * dt)) + 1) * np.array([1.0, 0.0, 1.0])


@pytest.mark.parametrize(("name", "task"), [("quadruped-3d", "natural-walk"), ("hexapod-3d", "turn-left"),
                                            ("quadruped-2d", "natural-walk"), ("crab-3d", "run"),
                                            ("quadruped-3d", "natural-walk-jitter")])
def test_evaluator_scores_equal_the_gait_analysis_of_the_replay(name, task):
    """The evaluator's fitness and penalties equal gait_report's metrics of the replay, through the formula (the
    jitter against the controller's frequency, with a weight that makes it count)."""
    spec = load_creature(name)
    t = Task.parse("natural-walk:jitter_weight=20:jitter_target=0.05") if task == "natural-walk-jitter" else Task(task)
    evaluator = make_evaluator(spec, t, device="cpu", seconds=SECONDS)
    programs = _programs(spec, 6)
    score = evaluator.evaluate(programs)
    feet = [leg.foot for leg in find_legs(spec)]
    for w in (0, 3, 5):
        traj, _ = evaluator.replay(programs[w], record_every=evaluator.record_every)
        terms = _terms_from_report(traj, feet, stride=programs[w].frequency[0])
        fitness, penalties = gait_fitness(t.gait, terms, body_length=spec.body_length, duration=SECONDS)
        if task == "natural-walk-jitter":
            assert terms.jitter[0] > 0.05 and penalties["jitter"][0] > 0  # the term is live
        if score.failed[w]:
            continue
        np.testing.assert_allclose(score.fitness[w], fitness[0], rtol=1e-9, atol=1e-9)
        for k, v in penalties.items():
            np.testing.assert_allclose(score.penalties[k][w], v[0], rtol=1e-9, atol=1e-9, err_msg=k)


def test_batched_terms_equal_the_report_world_by_world():
    """gait_terms over a batch gives each world what gait_report gives it alone (random gaits, 3D)."""
    spec = load_creature("quadruped-3d")
    evaluator = make_evaluator(spec, Task("natural-walk"), device="cpu", seconds=SECONDS)
    programs = _programs(spec, 4, seed=7)
    feet = [leg.foot for leg in find_legs(spec)]
    trajs = [evaluator.replay(p, record_every=evaluator.record_every)[0] for p in programs]
    strides = np.array([p.frequency[0] for p in programs])
    batch = gait_terms(spec, trajs[0].times, np.stack([t.positions for t in trajs]), feet, stride_frequency=strides)
    for w, traj in enumerate(trajs):
        one = _terms_from_report(traj, feet, stride=strides[w])
        for f in dataclasses.fields(GaitTerms):
            np.testing.assert_allclose(getattr(batch, f.name)[w], getattr(one, f.name)[0], rtol=1e-12, atol=1e-12,
                                       err_msg=f.name)


def _terms(**changes) -> GaitTerms:
    """One world that meets every natural-walk target, moving 5 body lengths (L = 1 m) in 10 s."""
    base = dict(forward_distance=np.array([5.0]), lateral_drift=np.array([0.0]), mean_speed=np.array([0.5]),
                heading_error_deg=np.array([2.0]), net_yaw_deg=np.array([3.0]), tilt_mean_deg=np.array([4.0]),
                stance_slip=np.array([0.05]), foot_contact_share=np.array([1.0]), foot_down_share=np.array([1.0]),
                duty_factors=np.array([[0.5, 0.6]]), backward_share=np.array([0.0]), jitter=np.array([0.1]))
    base.update({k: np.atleast_1d(np.asarray(v, dtype=np.float64)) for k, v in changes.items()})
    if "duty_factors" in changes:
        base["duty_factors"] = np.atleast_2d(changes["duty_factors"])
    return GaitTerms(**base)


def test_a_gait_within_every_target_scores_its_distance():
    """No hinge is active inside the targets: fitness is the forward distance."""
    fitness, penalties = gait_fitness(GaitObjective(), _terms(), body_length=1.0, duration=10.0)
    assert fitness[0] == pytest.approx(5.0)
    assert all(v[0] == 0.0 for v in penalties.values())


@pytest.mark.parametrize(("field", "value", "penalty", "expected"), [
    ("stance_slip", 0.32, "slip", 25.0 * 0.2),
    ("stance_slip", np.nan, "slip", 25.0 * (SLIP_CAP - 0.12)),
    ("foot_down_share", 0.85, "flight", 20.0 * 0.10),
    ("foot_contact_share", 0.75, "contact", 60.0 * 0.20),
    ("net_yaw_deg", -30.0, "yaw", 0.25 * 20.0),
    ("heading_error_deg", 90.0, "heading", 0.25 * 80.0),
    ("tilt_mean_deg", 18.0, "tilt", 2.0 * 10.0),
    ("duty_factors", [0.1, 0.9], "duty", 10.0 * (0.2 + 0.1) / 2),
    ("backward_share", 0.25, "backward", 10.0 * 0.2),
    ("forward_distance", 1.0, "distance", 10.0 * 2.0),
    ("lateral_drift", -2.0, "lateral", 2.0),
])
def test_each_hinge_costs_its_weight_times_the_excess(field, value, penalty, expected):
    """Each metric past its target costs weight × excess body lengths, and only its own hinge moves."""
    penalties = gait_penalties(GaitObjective(), _terms(**{field: value}), body_length=1.0, duration=10.0)
    assert penalties[penalty][0] == pytest.approx(expected)
    assert all(v[0] == 0.0 for k, v in penalties.items() if k != penalty)


def test_turn_scores_yaw_off_the_commanded_rate():
    """turn-left wants +10 deg/s: 100 deg in 10 s costs nothing, none (100 - 10) deg x weight, right turns more."""
    o = GaitObjective.for_task("turn-left")
    cost = lambda yaw: gait_penalties(o, _terms(net_yaw_deg=yaw), body_length=1.0, duration=10.0)["yaw"][0]  # noqa: E731
    assert cost(100.0) == 0.0
    assert cost(0.0) == pytest.approx(0.25 * 90.0)
    assert cost(-100.0) > cost(0.0)


def test_run_wants_speed():
    """run: below its target speed every missing body length per second costs speed_weight per second."""
    o = GaitObjective.for_task("run")
    penalties = gait_penalties(o, _terms(forward_distance=5.0), body_length=1.0, duration=10.0)
    assert penalties["speed"][0] == pytest.approx(10.0 * (2.5 - 0.5) * 10.0)


def test_standing_still_scores_below_a_slow_clean_walk():
    """A relaxed creature (no actuation) scores far below zero: standing still cannot win a natural walk."""
    spec = load_creature("quadruped-3d")
    evaluator = make_evaluator(spec, Task("natural-walk"), device="cpu", seconds=SECONDS)
    layout = gait_layout(spec)
    still = np.zeros(layout.dimension)
    still[layout.names.index("frequency")] = 0.0
    for name in layout.names:
        if name.endswith("offset"):
            still[layout.names.index(name)] = 0.5  # offset 0: the muscles' rest length
    score = evaluator.evaluate([layout.program(still)])
    assert score.penalties["distance"][0] == pytest.approx(10.0 * 3.0 * SECONDS / 10.0, rel=0.05)
    assert score.fitness[0] < -0.5 * spec.body_length * 10.0


def test_task_round_trips_with_its_gait_table():
    """A natural-gait task with changed weights survives to_dict/from_dict and parse; others have no gait table."""
    t = Task.parse("natural-walk:slip_weight=40:loop_weight=10")
    assert t.gait.slip_weight == 40.0 and t.loop_weight == 10.0
    assert Task.from_dict(t.to_dict()) == t
    assert "gait" not in Task("walk").to_dict()
    assert Task("turn-right").gait.yaw_rate_deg < 0


@pytest.mark.parametrize(("make", "match"), [
    (lambda: Task.from_dict({"name": "walk", "gait": {"slip_weight": 1.0}}), "applies to the tasks"),
    (lambda: Task.from_dict({"name": "natural-walk", "gait": {"slip": 1.0}}), "unknown keys"),
    (lambda: Task.parse("natural-walk:slip_weight=-1"), "slip_weight"),
    (lambda: Task.parse("walk:slip_weight=1"), "KEY among"),
    (lambda: GaitObjective(duty_low=0.9, duty_high=0.2), "duty_low"),
])
def test_bad_gait_tables_are_refused(make, match):
    """Misplaced, unknown or out-of-range objective settings raise a ValueError naming them."""
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize(("name", "task", "match"), [("quadruped-2d", "turn-left", "cannot turn"),
                                                     ("worm-2d", "natural-walk", "has no legs"),
                                                     ("starfish-3d", "run", "has no legs")])
def test_tasks_that_cannot_apply_are_refused_in_one_line(name, task, match):
    """A 2D creature asked to turn, or a creature with no feet asked to walk naturally: one clear error line."""
    with pytest.raises(ValueError, match=match) as info:
        make_evaluator(load_creature(name), Task(task), device="cpu", seconds=1.0)
    assert "\n" not in str(info.value)


def test_a_worlds_score_does_not_depend_on_its_batch():
    """A genome scores bit for bit the same alone as among others (so a replay reproduces its logged fitness)."""
    spec = load_creature("hexapod-3d")
    evaluator = make_evaluator(spec, Task("natural-walk", loop_weight=10.0), device="cpu", seconds=SECONDS)
    programs = _programs(spec, 9, seed=11)
    together = evaluator.evaluate(programs)
    for w in (0, 4, 8):
        alone = evaluator.evaluate([programs[w]])
        assert alone.fitness[0] == together.fitness[w]
        assert all(alone.penalties[k][0] == together.penalties[k][w] for k in alone.penalties)


def test_distance_past_the_walking_cap_earns_a_tenth():
    """Past max_body_lengths (per 10 s) a body length earns excess_reward; a run has no cap."""
    walk = GaitObjective()
    far, _ = gait_fitness(walk, _terms(forward_distance=10.0), body_length=1.0, duration=10.0)
    assert far[0] == pytest.approx(6.0 + 0.1 * 4.0)
    half, _ = gait_fitness(walk, _terms(forward_distance=4.0), body_length=1.0, duration=5.0)
    assert half[0] == pytest.approx(3.0 + 0.1 * 1.0)
    run = GaitObjective.for_task("run")
    fast, penalties = gait_fitness(run, _terms(forward_distance=30.0, mean_speed=3.0), body_length=1.0, duration=10.0)
    assert fast[0] == pytest.approx(30.0) and penalties["speed"][0] == 0.0


def test_a_declared_forward_axis_turns_sideways_travel_into_forward_travel():
    """A body sliding along +z is broadside (90°) for a +x creature and straight ahead for one declaring +z."""
    spec = load_creature("crab-3d")
    times = np.arange(101) * 0.02
    positions = spec.rest_positions[None] + np.outer(0.1 * times, [0.0, 0.0, 1.0])[:, None, :]
    feet = [leg.foot for leg in find_legs(spec)]
    default = gait_terms(spec, times, positions[None], feet)
    sideways = gait_terms(dataclasses.replace(spec, forward=(0.0, 0.0, 1.0)), times, positions[None], feet)
    assert default.heading_error_deg[0] == pytest.approx(90.0, abs=1e-6)
    assert default.forward_distance[0] == pytest.approx(0.0, abs=1e-9)
    assert sideways.heading_error_deg[0] == pytest.approx(0.0, abs=1e-6)
    assert sideways.forward_distance[0] == pytest.approx(0.2, rel=1e-6)


def test_forward_axis_round_trips_through_files_and_is_validated(tmp_path):
    """A declared forward axis survives TOML and JSON; the default is not written; bad axes name the field."""
    from crawlies.creatures.format import save_creature, spec_from_dict, spec_to_dict
    from crawlies.creatures.spec import CreatureFormatError

    spec = dataclasses.replace(load_creature("crab-3d"), forward=(0.0, 0.0, 1.0))
    for suffix in (".toml", ".json"):
        path = save_creature(spec, tmp_path / f"crab{suffix}")
        assert load_creature(path).forward == (0.0, 0.0, 1.0)
    assert "forward" not in spec_to_dict(load_creature("crab-3d"))
    data = spec_to_dict(load_creature("worm-2d"))
    for bad in ([0, 1, 0], [2, 0, 0], [1, 0], ["x", 0, 0], [0, 0, 1]):  # the last: a 2D creature must face ±x
        data["forward"] = bad
        with pytest.raises(CreatureFormatError, match="field 'forward'"):
            spec_from_dict(data)
