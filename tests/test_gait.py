"""Gait analysis on synthetic motions whose answers are known by construction: the root-frame fit, heading,
yaw, slip, footfall patterns and gait names, tilt, effort, and the errors of bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from crawlies.creatures import CreatureBuilder
from crawlies.creatures.bodyframe import euler_angles, euler_rotation, fit_rotations, forward_axis
from crawlies.creatures.footfall import debounce, name_gait, phase_offsets, stride_frequency
from crawlies.creatures.gait import GaitReport, gait_report, jitter, smooth
from crawlies.creatures.trajectory import Trajectory

FPS = 100.0
RADIUS = 0.02
#: Swing feet start 1 cm up (above the 5 mm contact margin) and peak this high above the ground [m].
CLEARANCE = 0.04
#: Limb phases of Hildebrand's gaits (LH, LF, RF, RH) with a duty factor that suits each.
PATTERNS = {
    "trot": ((0.0, 0.5, 0.0, 0.5), 0.6),
    "pace": ((0.0, 0.0, 0.5, 0.5), 0.6),
    "walk": ((0.0, 0.25, 0.75, 0.5), 0.75),
    "bound": ((0.0, 0.5, 0.5, 0.0), 0.4),
    "pronk": ((0.0, 0.0, 0.0, 0.0), 0.4),
    "gallop": ((0.0, 0.5, 0.7, 0.2), 0.4),
}


def _box(dims: int = 3):
    """Four hips, a top node and four light feet (LH, LF, RF, RH = nodes 5-8) resting on the ground; 2D: two
    hips, a top node and two feet (hind = 3, fore = 4)."""
    b = CreatureBuilder(dims, "box")
    corners = [(-0.2, -0.1), (0.2, -0.1), (0.2, 0.1), (-0.2, 0.1)] if dims == 3 else [(-0.2, 0.0), (0.2, 0.0)]
    for x, z in corners:
        b.node((x, 0.2, z), mass=1.0, radius=RADIUS)
    b.node((0.0, 0.3, 0.0), mass=1.0, radius=RADIUS)
    top = len(corners)
    for k, (x, z) in enumerate(corners):
        b.bone(k, top)
        b.bone(k, b.node((x, RADIUS, z), mass=0.05, radius=RADIUS))
    return b.build()


def _traj(spec, positions, **metadata) -> Trajectory:
    frames = len(positions)
    empty = np.zeros((frames, 0))
    return Trajectory(np.arange(frames) / FPS, np.asarray(positions, dtype=np.float64), empty, empty, empty,
                      creature=spec, metadata=metadata)


def _rigid(spec, com, rotations):
    """Node positions (F, N, 3) of the rest pose rotated by ``rotations`` (F, 3, 3) about its COM, moved to ``com``."""
    offsets = spec.rest_positions - spec.rest_com
    return com[:, None, :] + np.einsum("fij,nj->fni", rotations, offsets)


def _times(seconds: float):
    return np.arange(round(seconds * FPS)) / FPS


def _footfalls(pattern: str, *, seconds: float = 8.0, frequency: float = 1.5, speed: float = 0.3):
    """A box walking along +x at ``speed``, its feet following ``pattern``: a foot in stance stays put,
    in swing it lifts (to :data:`CLEARANCE`) and moves a stride forward."""
    spec = _box()
    phases, duty = PATTERNS[pattern]
    t = _times(seconds)
    p = np.repeat(spec.rest_positions[None], len(t), axis=0)
    p[:, :5, 0] += speed * t[:, None]
    stride = speed / frequency
    for k, phase in enumerate(phases):
        cycle = frequency * t - phase
        n, u = np.floor(cycle), cycle - np.floor(cycle)
        swing = np.clip((u - duty) / (1.0 - duty), 0.0, 1.0)
        p[:, 5 + k, 0] += stride * (n + swing + phase)
        p[:, 5 + k, 1] += np.where(u < duty, 0.0, 0.01 + (CLEARANCE - 0.01) * np.sin(np.pi * swing))
    return spec, _traj(spec, p)


# -- the root frame ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("forward", [(1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (-1.0, 0.0, 1.0)])
def test_root_frame_fit_recovers_a_known_rotation_and_translation(forward):
    """The weighted Kabsch fit maps the rest pose onto each frame exactly, and its Euler angles are the ones applied."""
    rng = np.random.default_rng(3)
    rest, masses = rng.normal(0.0, 0.3, (9, 3)), rng.uniform(0.2, 2.0, 9)
    axis = forward_axis(forward, dims=3)
    angles = [(0.3, 0.2, -0.4), (-2.5, -0.6, 1.1), (3.0, 1.2, 0.05)]
    rotations = np.stack([euler_rotation(*a, forward=axis) for a in angles])
    shift = rng.normal(0.0, 1.0, (3, 3))
    com_rest = masses @ rest / masses.sum()
    positions = shift[:, None, :] + np.einsum("fij,nj->fni", rotations, rest - com_rest)
    com, fitted = fit_rotations(positions, rest, masses, planar=False)
    np.testing.assert_allclose(fitted, rotations, atol=1e-12)
    np.testing.assert_allclose(com, shift, atol=1e-12)
    yaw, pitch, roll = euler_angles(fitted, axis, planar=False)
    np.testing.assert_allclose(np.c_[np.mod(yaw + np.pi, 2 * np.pi) - np.pi, pitch, roll], angles, atol=1e-12)


def test_root_frame_fit_is_mass_weighted():
    """Heavy nodes moved rigidly and a feather-light one moved anywhere: the fit follows the heavy ones."""
    rng = np.random.default_rng(5)
    rest = rng.normal(0.0, 0.3, (6, 3))
    masses = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1e-9])
    rotation = euler_rotation(0.7, -0.3, 0.2, forward=np.array([1.0, 0.0, 0.0]))
    moved = rest @ rotation.T
    moved[5] += (2.0, -1.0, 3.0)
    _, fitted = fit_rotations(moved[None], rest, masses, planar=False)
    np.testing.assert_allclose(fitted[0], rotation, atol=1e-7)
    _, unweighted = fit_rotations(moved[None], rest, np.ones(6), planar=False)
    assert np.abs(unweighted[0] - rotation).max() > 0.05


def test_euler_conventions():
    """Positive yaw turns +x towards -z (left), positive pitch lifts the nose, positive roll drops the right side."""
    x = np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(euler_rotation(0.5, 0.0, 0.0, forward=x) @ x, [math.cos(0.5), 0.0, -math.sin(0.5)])
    assert (euler_rotation(0.0, 0.5, 0.0, forward=x) @ x)[1] > 0.4
    assert (euler_rotation(0.0, 0.0, 0.5, forward=x) @ np.array([0.0, 0.0, 1.0]))[1] < -0.4


def test_loop_finder_imports_the_root_frame_from_bodyframe():
    """render/loop.py's root-frame names are bodyframe's own objects (moved, not copied)."""
    from crawlies.creatures import bodyframe
    from crawlies.render import loop

    for name in ("BodyFacts", "yaw_matrices", "root_motion", "body_pose", "checked_frames", "sample_positions"):
        assert getattr(loop, name) is getattr(bodyframe, name)


# -- travel --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("side", [1.0, -1.0])
def test_body_sliding_sideways(side):
    """A body sliding along its lateral axis with planted-looking feet: heading 90°, slip 1, all drift lateral."""
    spec = _box()
    t = _times(4.0)
    com = spec.rest_com + np.outer(t, [0.0, 0.0, 0.25 * side])
    r = gait_report(_traj(spec, _rigid(spec, com, np.broadcast_to(np.eye(3), (len(t), 3, 3)))))
    assert r.heading_error_deg == pytest.approx(90.0, abs=1e-9)
    assert r.stance_slip == pytest.approx(1.0, rel=1e-9)
    assert all(f.stance_slip == pytest.approx(1.0, rel=1e-9) for f in r.feet)
    assert r.lateral_drift == pytest.approx(0.25 * side * t[-1], rel=1e-9)
    assert r.forward_distance == pytest.approx(0.0, abs=1e-12)
    assert r.straightness == pytest.approx(1.0) and r.net_yaw_deg == pytest.approx(0.0, abs=1e-9)
    assert r.mean_speed == pytest.approx(0.25, rel=1e-9)
    assert [f.node for f in r.feet] == [5, 6, 7, 8] and r.gait == "no steps"


def test_heading_error_is_speed_weighted():
    """2 s forward at 0.3 m/s, then 2 s sideways at 0.1 m/s: (0.3 × 0° + 0.1 × 90°) / 0.4 = 22.5° (not 45°)."""
    spec = _box()
    t = _times(4.0)
    late = np.maximum(t - 2.0, 0.0)
    com = spec.rest_com + np.c_[0.3 * np.minimum(t, 2.0), np.zeros_like(t), 0.1 * late]
    r = gait_report(_traj(spec, _rigid(spec, com, np.broadcast_to(np.eye(3), (len(t), 3, 3)))))
    assert r.heading_error_deg == pytest.approx(22.5, abs=0.5)
    assert r.lateral_drift == pytest.approx(0.1 * late[-1], rel=1e-3)


@pytest.mark.parametrize("rate", [0.4, -3.0])
def test_body_spinning_at_a_constant_rate(rate):
    """A body spinning in place turns rate × time (unwrapped past ±180°); with no travel, heading is None."""
    spec = _box()
    t = _times(5.0)
    axis = np.array([1.0, 0.0, 0.0])
    rotations = np.stack([euler_rotation(rate * s, 0.0, 0.0, forward=axis) for s in t])
    r = gait_report(_traj(spec, _rigid(spec, np.repeat(spec.rest_com[None], len(t), axis=0), rotations)))
    assert r.net_yaw_deg == pytest.approx(math.degrees(rate * t[-1]), rel=1e-9)
    assert r.heading_error_deg is None and r.straightness is None and r.stance_slip is None
    assert r.tilt_max_deg == pytest.approx(0.0, abs=1e-6)


def test_body_walking_a_circle_facing_its_path():
    """A body turning as it walks forward on a circle: heading 0, no lateral drift, yaw and straightness of the arc."""
    spec = _box()
    t = _times(8.0)
    rate, radius = math.pi / t[-1], 0.5  # half a turn to the left (+yaw: +x towards -z)
    yaw = rate * t
    com = spec.rest_com + radius * np.c_[np.sin(yaw), np.zeros_like(t), np.cos(yaw) - 1.0]
    rotations = np.stack([euler_rotation(a, 0.0, 0.0, forward=np.array([1.0, 0.0, 0.0])) for a in yaw])
    r = gait_report(_traj(spec, _rigid(spec, com, rotations)))
    assert r.heading_error_deg == pytest.approx(0.0, abs=0.05)
    assert abs(r.lateral_drift) < 1e-4
    assert r.net_yaw_deg == pytest.approx(180.0, rel=1e-9)
    assert r.straightness == pytest.approx(2.0 / math.pi, rel=1e-3)
    assert r.forward_distance == pytest.approx(math.pi * radius, rel=1e-3)


@pytest.mark.parametrize(("forward", "direction", "expected", "labels"), [
    (None, 1.0, 0.0, ["hind", "fore"]), (None, -1.0, 180.0, ["hind", "fore"]),
    ((-1.0, 0.0, 0.0), 1.0, 180.0, ["fore", "hind"])])
def test_2d_heading_is_forward_or_backward(forward, direction, expected, labels):
    """A 2D creature's heading error is 0° forward and 180° backward along its ±x forward axis; yaw, roll and
    lateral drift do not apply."""
    spec = _box(dims=2)
    t = _times(3.0)
    com = spec.rest_com + np.outer(t, [0.2 * direction, 0.0, 0.0])
    r = gait_report(_traj(spec, _rigid(spec, com, np.broadcast_to(np.eye(3), (len(t), 3, 3)))), forward=forward)
    assert r.heading_error_deg == pytest.approx(expected, abs=1e-9)
    assert r.net_yaw_deg is None and r.roll_mean_deg is None and r.lateral_drift is None
    assert [f.label for f in r.feet] == labels


# -- feet ----------------------------------------------------------------------------------------------------------
def test_planted_feet_do_not_slip():
    """Feet that never move while the body sways over them: slip 0 (the body's speed is not the feet's)."""
    spec = _box()
    t = _times(4.0)
    p = np.repeat(spec.rest_positions[None], len(t), axis=0)
    p[:, :5, 0] += 0.05 * np.sin(2 * np.pi * t)[:, None]
    r = gait_report(_traj(spec, p))
    assert r.mean_speed > 0.1
    assert r.stance_slip == 0.0 and all(f.stance_slip == 0.0 and f.slip_speed == 0.0 for f in r.feet)


@pytest.mark.parametrize("pattern", list(PATTERNS))
def test_known_footfall_pattern(pattern):
    """Hildebrand's gaits: duty factors, stride frequency, phase offsets (from the left hind), clearance and name;
    feet that move only in swing do not slip."""
    phases, duty = PATTERNS[pattern]
    _, traj = _footfalls(pattern)
    r = gait_report(traj)
    assert [f.label for f in r.feet] == ["LH", "LF", "RF", "RH"]
    assert r.gait == pattern
    assert r.stride_frequency == pytest.approx(1.5, abs=0.01)
    for foot, phase in zip(r.feet, phases, strict=True):
        assert foot.duty_factor == pytest.approx(duty, abs=0.015)
        assert abs((foot.phase - phase + 0.5) % 1.0 - 0.5) < 0.015
        assert foot.clearance == pytest.approx(CLEARANCE, rel=2e-3)
        assert foot.stance_slip == pytest.approx(0.0, abs=1e-9)
        assert foot.steps == 12 - int(phase == 0.0)  # touchdowns at (n + phase) / f in (0, 8) s
    assert r.heading_error_deg < 0.5  # the legs' swing wobbles the fitted body frame a little
    assert r.foot_contact_share == 1.0


def test_flight_phases_lower_the_foot_down_share():
    """A pronk with duty 0.4 has every foot up for 60 % of the frames; a trot always has a foot down."""
    assert gait_report(_footfalls("pronk")[1]).foot_down_share == pytest.approx(0.4, abs=0.015)
    assert gait_report(_footfalls("trot")[1]).foot_down_share == 1.0


def test_contacts_by_other_nodes_count_against_the_feet():
    """A belly node dragging in 25 % of the frames is no foot (the rest pose does not stand on it): its contacts
    count against the feet's share."""
    spec, traj = _footfalls("trot")
    p = traj.positions.copy()
    frames = np.arange(len(p)) % 4 == 0  # every 4th frame
    p[frames, 4, 1] = RADIUS
    r = gait_report(_traj(spec, p))
    assert [f.node for f in r.feet] == [5, 6, 7, 8]
    foot_contacts = sum(f.duty_factor for f in r.feet) * len(p)
    assert r.foot_contact_share == pytest.approx(foot_contacts / (foot_contacts + frames.sum()), rel=1e-6)


def test_chatter_is_not_a_step():
    """Contact gaps and blips shorter than the minimum phase are merged: one stance, one step."""
    stance = np.zeros((40, 1), dtype=bool)
    stance[10:30] = True
    noisy = stance.copy()
    noisy[15, 0] = noisy[20, 0] = False
    noisy[35, 0] = True
    np.testing.assert_array_equal(debounce(noisy, 3), stance)


def test_gait_names_need_the_pattern():
    """Names only where the phases match (a trot with one foot off by a third of a stride is irregular);
    two feet alternating walk or run by their duty factor, in phase they hop."""
    assert name_gait({"LH": 0.0, "LF": 0.5, "RF": 0.0, "RH": 0.83}, 0.6) == "irregular"
    assert name_gait({"fore": 0.0, "hind": 0.5}, 0.6) == "walk"
    assert name_gait({"fore": 0.0, "hind": 0.5}, 0.3) == "run"
    assert name_gait({"fore": 0.0, "hind": 0.02}, 0.3) == "hop"
    assert name_gait({"LH": 0.0, "LF": 0.5, "RF": math.nan, "RH": 0.5}, 0.6) == "irregular"
    tripod = {"L1": 0.0, "R2": 0.0, "L3": 0.0, "R1": 0.5, "L2": 0.5, "R3": 0.5}
    assert name_gait(tripod, 0.5) == "tripod"


def test_stride_frequency_and_phases_of_square_waves():
    """Square-wave stances at 2.2 Hz: the frequency and a quarter-stride lag come back; a foot that never
    lifts has no phase."""
    t = np.arange(1000) / FPS
    stance = np.stack([(2.2 * t) % 1.0 < 0.5, (2.2 * t - 0.25) % 1.0 < 0.5, np.ones_like(t, dtype=bool)], axis=1)
    frequency = stride_frequency(stance, t)
    assert frequency == pytest.approx(2.2, abs=0.005)
    for reference in (0, 2):  # a reference foot without a phase falls back to the first with one
        phases = phase_offsets(stance, t, frequency, reference=reference)
        assert phases[0] == 0.0 and phases[1] == pytest.approx(0.25, abs=0.01) and math.isnan(phases[2])


# -- posture -------------------------------------------------------------------------------------------------------
def test_tilted_body_roll_is_known():
    """A body rocking ±20° about its forward axis (resting on whichever side is down): mean |roll| 2A/π, max A,
    no pitch; held at +20° it rests on its right feet."""
    spec = _box()
    t = _times(4.0)
    amplitude = math.radians(20.0)
    roll = amplitude * np.sin(2 * np.pi * 0.5 * t)
    axis = np.array([1.0, 0.0, 0.0])
    p = _rigid(spec, np.repeat(spec.rest_com[None], len(t), axis=0),
               np.stack([euler_rotation(0.0, 0.0, a, forward=axis) for a in roll]))
    p[..., 1] -= (p[..., 1] - RADIUS).min(axis=1)[:, None]
    r = gait_report(_traj(spec, p))
    assert r.roll_mean_deg == pytest.approx(math.degrees(2 * amplitude / math.pi), rel=2e-3)
    assert r.roll_max_deg == pytest.approx(20.0, rel=1e-9)
    assert r.pitch_max_deg == pytest.approx(0.0, abs=1e-9)
    assert r.tilt_mean_deg == pytest.approx(r.roll_mean_deg, rel=1e-9)
    held = _rigid(spec, np.repeat(spec.rest_com[None], 50, axis=0),
                  np.repeat(euler_rotation(0.0, 0.0, amplitude, forward=axis)[None], 50, axis=0))
    held[..., 1] -= (held[..., 1] - RADIUS).min()
    report = gait_report(_traj(spec, held))
    assert [f.node for f in report.feet] == [7, 8] and report.roll_mean_deg == pytest.approx(20.0)


def test_pitch_and_bounce():
    """A body pitched 10° nose up, bobbing 1 cm: pitch 10°, no roll, bounce 1 cm / √2."""
    spec = _box()
    t = _times(4.0)
    axis = np.array([1.0, 0.0, 0.0])
    com = spec.rest_com + np.outer(0.01 * np.sin(2 * np.pi * t), [0.0, 1.0, 0.0])
    p = _rigid(spec, com, np.repeat(euler_rotation(0.0, math.radians(10.0), 0.0, forward=axis)[None], len(t), 0))
    r = gait_report(_traj(spec, p), feet=[5, 6, 7, 8])
    assert r.pitch_mean_deg == pytest.approx(10.0, rel=1e-9) and r.roll_max_deg == pytest.approx(0.0, abs=1e-9)
    assert r.bounce == pytest.approx(0.01 / math.sqrt(2.0), rel=1e-3)


# -- effort and quality --------------------------------------------------------------------------------------------
def test_cost_of_transport_and_froude_number():
    """CoT = W / (m g L) from the recorded work (None once frames are dropped); Fr = v² / (g l), l the rest COM
    height above the feet's ground points."""
    spec, traj = _footfalls("trot")
    r = gait_report(_traj(spec, traj.positions, work=12.0))
    assert r.cost_of_transport == pytest.approx(12.0 / (spec.total_mass * 9.81 * r.path_length))
    leg = spec.rest_com[1]
    assert r.leg_length == pytest.approx(leg) and r.froude == pytest.approx(0.3**2 / (9.81 * leg), rel=1e-3)
    assert gait_report(_traj(spec, traj.positions, work=12.0), settle=1.0).cost_of_transport is None
    assert gait_report(traj).cost_of_transport is None


def test_jitter_is_the_energy_share_above_twice_the_stride():
    """Velocities at the stride frequency and at 5× it: the share above 2× is the fast component's energy share."""
    t = np.arange(2000) / FPS
    v = np.zeros((len(t), 2, 3))
    v[:, 0, 0] = 0.3 + 1.0 * np.sin(2 * np.pi * 1.5 * t)
    v[:, 1, 1] = 0.5 * np.sin(2 * np.pi * 7.5 * t)
    share = jitter(v, np.array([1.0, 2.0]), 1.0 / FPS, 1.5)
    assert share == pytest.approx(2.0 * 0.25 / (1.0 + 2.0 * 0.25), rel=1e-3)


def test_periodic_gait_loops():
    """A periodic trot's most periodic window closes to a tiny loop error."""
    r = gait_report(_footfalls("trot")[1])
    assert r.loop_periodic is True and r.loop_error < 1e-3


def test_smoothing_keeps_constant_velocity():
    """The COM's moving average (with point-reflected ends) leaves motion at constant velocity unchanged."""
    x = np.outer(np.arange(50) * 0.01, [1.0, 2.0, -3.0]) + 5.0
    np.testing.assert_allclose(smooth(x, 11), x, atol=1e-12)


def test_report_outputs():
    """to_dict is strict JSON with every field but the series; the Markdown names the gait and every foot."""
    r = gait_report(_footfalls("trot")[1])
    doc = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert set(doc) == {f for f in GaitReport.__dataclass_fields__ if f != "series"}
    assert doc["gait"] == "trot" and len(doc["feet"]) == 4 and doc["cost_of_transport"] is None
    text = r.to_markdown()
    assert "| gait | trot |" in text and all(f"| {label} |" in text for label in ("LH", "LF", "RF", "RH"))


# -- bad input -----------------------------------------------------------------------------------------------------
def test_trajectory_without_a_creature_is_one_clear_error():
    """No creature: one line saying the analysis needs it."""
    _, traj = _footfalls("trot")
    empty = np.zeros((len(traj.times), 0))
    with pytest.raises(ValueError, match="no creature") as info:
        gait_report(Trajectory(traj.times, traj.positions, empty, empty, empty))
    assert "\n" not in str(info.value)


def test_creature_without_feet_is_one_clear_error():
    """A body that never touches the ground has no feet: one line naming the creature."""
    spec = _box()
    p = np.repeat(spec.rest_positions[None], 100, axis=0)
    p[..., 1] += 0.5
    with pytest.raises(ValueError, match=r"box: no feet") as info:
        gait_report(_traj(spec, p))
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(("kwargs", "message"), [({"forward": (0.0, 1.0, 0.0)}, "forward"),
                                                 ({"feet": [99]}, "feet"), ({"settle": 100.0}, "settle")])
def test_bad_arguments(kwargs, message):
    """A vertical forward axis, a foot that is no node, or a settle past the end: a ValueError naming the field."""
    with pytest.raises(ValueError, match=message):
        gait_report(_footfalls("trot", seconds=2.0)[1], **kwargs)


def test_2d_forward_must_lie_along_x():
    """A 2D creature's forward axis is ±x."""
    spec = _box(dims=2)
    with pytest.raises(ValueError, match="2D"):
        gait_report(_traj(spec, np.repeat(spec.rest_positions[None], 50, axis=0)), forward=(0.0, 0.0, 1.0))


# -- the command ---------------------------------------------------------------------------------------------------
def test_cli_gait_writes_its_files_and_refuses_to_overwrite(tmp_path, capsys):
    """`crawlies gait traj.npz --out DIR` prints the table and writes the four files; a second run refuses to replace
    them (naming the file) unless --overwrite."""
    from crawlies.cli import main
    from crawlies.commands.gait import OUTPUTS

    source = _footfalls("trot")[1].save(tmp_path / "traj.npz")
    out = tmp_path / "report"
    assert main(["gait", str(source), "--out", str(out)]) == 0
    assert "| gait | trot |" in capsys.readouterr().out
    doc = json.loads((out / "gait.json").read_text())
    assert doc["gait"] == "trot" and doc["source"] == str(source)
    for name in OUTPUTS:
        assert (out / name).stat().st_size > 0
    assert (out / "gait-diagram.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["gait", str(source), "--out", str(out)]) == 2
    assert f"{out / 'gait.json'} exists; pass --overwrite to replace it" in capsys.readouterr().err
    assert main(["gait", str(source), "--out", str(out), "--overwrite", "--forward", "0,0,1"]) == 0
    assert json.loads((out / "gait.json").read_text())["heading_error_deg"] == pytest.approx(90.0, abs=1.0)


def test_cli_gait_bad_input_is_one_line(tmp_path, capsys):
    """A run directory without best.json, a bad --forward, and a trajectory without a creature: one error line each."""
    from crawlies.cli import main

    _, traj = _footfalls("trot", seconds=2.0)
    empty = np.zeros((len(traj.times), 0))
    bare = Trajectory(traj.times, traj.positions, empty, empty, empty).save(tmp_path / "bare.npz")
    for argv, message in ((["gait", str(tmp_path)], "must contain best.json"),
                          (["gait", str(bare), "--forward", "x"], "--forward"),
                          (["gait", str(bare), "--out", str(tmp_path / "o")], "no creature")):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1


def test_gait_report_is_public():
    """`crawlies.gait_report` is the analysis itself."""
    import crawlies

    assert crawlies.gait_report is gait_report


def test_cli_gait_feet_are_the_legs_feet_unless_asked_for_contact(tmp_path, capsys):
    """For a legged creature `crawlies gait` measures its legs' feet (what the natural-gait tasks score), even
    when other nodes touch the ground; `--feet contact` measures the nodes that touch it instead."""
    from crawlies.cli import main
    from crawlies.creatures.format import load_creature
    from crawlies.creatures.limbs import find_legs

    spec = load_creature("quadruped-3d")
    legs = sorted(leg.foot for leg in find_legs(spec))
    flat = np.repeat(spec.rest_positions[None], 60, axis=0)
    flat[..., 1] = np.array([n.radius for n in spec.nodes])[None, :] * 0.9  # on its belly ...
    flat[:, legs, 1] = 0.3  # ... with its feet in the air
    source = _traj(spec, flat).save(tmp_path / "belly.npz")
    assert main(["gait", str(source), "--out", str(tmp_path / "legs")]) == 0
    assert sorted(f["node"] for f in json.loads((tmp_path / "legs" / "gait.json").read_text())["feet"]) == legs
    assert main(["gait", str(source), "--out", str(tmp_path / "contact"), "--feet", "contact"]) == 0
    contact = [f["node"] for f in json.loads((tmp_path / "contact" / "gait.json").read_text())["feet"]]
    assert contact and not set(legs) & set(contact)
    capsys.readouterr()
