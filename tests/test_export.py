"""glTF export and loopable clips: the Khronos validator, round trips through the file, and the loop search."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pygltflib
import pytest

from crawlies.creatures import CreatureBuilder
from crawlies.creatures.bodyframe import BodyFacts, body_pose, root_motion, sample_positions, yaw_matrices
from crawlies.creatures.loop import find_loop
from crawlies.creatures.trajectory import Trajectory
from crawlies.render.gltf_export import (
    arc_quaternions,
    export_gltf,
    load_gltf,
    quaternion_rotate,
    trajectory_from_gltf,
)

ROOT = Path(__file__).resolve().parents[1]
JS_DIR = ROOT / "tests" / "js"
VALIDATOR_VERSION = json.loads((JS_DIR / "package.json").read_text())["dependencies"]["gltf-validator"]
POSITION_TOLERANCE = 1e-5  # [m]: float32 keys of positions within a few metres of the origin
FPS = 100.0


# -- fixtures ------------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def validate():
    """A function running the Khronos glTF validator on files and returning its JSON reports.

    Installs ``gltf-validator`` (the version pinned in tests/js/package.json) once into a cache
    directory (``$CRAWLIES_GLTF_VALIDATOR_DIR``, default ``~/.cache/crawlies/gltf-validator-<version>``).
    """
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node and npm are needed for the Khronos glTF validator (apt-get install nodejs npm)")
    cache = Path(os.environ.get("CRAWLIES_GLTF_VALIDATOR_DIR",
                                Path.home() / ".cache" / "crawlies" / f"gltf-validator-{VALIDATOR_VERSION}"))
    module = cache / "node_modules" / "gltf-validator"
    if not (module / "package.json").is_file():
        cache.mkdir(parents=True, exist_ok=True)
        subprocess.run([npm, "install", "--prefix", str(cache), "--no-audit", "--no-fund", "--no-save",
                        f"gltf-validator@{VALIDATOR_VERSION}"], check=True, capture_output=True, timeout=600)

    def run(*paths: Path) -> list[dict]:
        done = subprocess.run([node, str(JS_DIR / "validate_gltf.cjs"), str(module), *map(str, paths)],
                              check=True, capture_output=True, text=True, timeout=120)
        return [json.loads(line) for line in done.stdout.splitlines()]

    return run


def _creature():
    """A small 3D creature with bones, two muscles and a claw, standing on the ground."""
    b = CreatureBuilder(dims=3, name="tester")
    r = 0.04
    i, j, k = b.node((0.0, r, 0.0), radius=r), b.node((0.3, r, 0.0), radius=r), b.node((0.15, r, 0.2), radius=r)
    top = b.node((0.15, 0.2, 0.07), radius=0.03, name="top")
    for a, c in ((i, j), (j, k), (k, i), (i, top), (j, top)):
        b.bone(a, c)
    b.muscle(k, top)
    b.muscle(i, k)
    b.claw(k, strength=5.0)
    return b.build()


def _motion(spec, *, period=0.8, seconds=5.0, speed=0.25, turn=0.0, chirp=0.0, seed=0) -> Trajectory:
    """A synthetic gait: a periodic deformation of the rest pose, travelling along x and turning at ``turn``."""
    t = np.arange(round(seconds * FPS) + 1) / FPS
    rng = np.random.default_rng(seed)
    rest = spec.rest_positions
    phase = 2.0 * np.pi * (t / period + 0.5 * chirp * t**2)
    body = (rest[None] + np.sin(phase)[:, None, None] * rng.normal(0.0, 0.02, rest.shape)
            + np.sin(2.0 * phase + 1.0)[:, None, None] * rng.normal(0.0, 0.01, rest.shape))
    com = spec.rest_com
    positions = np.einsum("fik,fnk->fni", yaw_matrices(turn * t), body - com) + com
    positions[..., 0] += speed * t[:, None]
    frames = len(t)
    grip = (np.sin(phase) > 0).astype(float)[:, None]
    return Trajectory(t, positions, np.ones((frames, 2)), np.stack([np.sin(phase), np.cos(phase)], axis=1),
                      grip, creature=spec, metadata={"test": True})


@pytest.fixture(scope="module")
def spec():
    return _creature()


@pytest.fixture(scope="module")
def gait(spec):
    return _motion(spec, turn=0.2)


def _issues(report: dict) -> list[str]:
    return [f"{m['code']} {m.get('pointer')}: {m['message']}" for m in report["issues"]["messages"]]


# -- the file --------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_export_passes_khronos_validator(validate, gait, tmp_path, suffix):
    """Whole and loop clips, .glb and .gltf, have no validator errors or warnings."""
    whole = export_gltf(gait, tmp_path / f"whole{suffix}", fps=30).path
    loop = export_gltf(gait, tmp_path / f"loop{suffix}", fps=30, loop=find_loop(gait)).path
    for report in validate(whole, loop):
        assert report["issues"]["numErrors"] == 0, _issues(report)
        assert report["issues"]["numWarnings"] == 0, _issues(report)
        assert report["info"]["animationCount"] == 1


def test_reload_has_expected_nodes_duration_and_keys(spec, gait, tmp_path):
    """pygltflib reads back one node per point mass, bone and muscle plus the root, and the sampled keys."""
    summary = export_gltf(gait, tmp_path / "clip.glb", fps=20)
    gltf = pygltflib.GLTF2.load(str(summary.path))
    assert len(gltf.nodes) == 1 + spec.node_count + len(spec.bones) + len(spec.muscles) == summary.node_count
    assert gltf.scenes[gltf.scene].nodes == [0] and len(gltf.nodes[0].children) == len(gltf.nodes) - 1
    animation = gltf.animations[0]
    times = load_gltf(summary.path).accessors[animation.samplers[0].input]
    assert times.count == summary.key_count == 5 * 20 + 1
    assert times.min == [0.0] and times.max[0] == pytest.approx(5.0)
    # keep mode: a translation per point mass, translation/rotation/scale per tube, scale per claw.
    assert len(animation.channels) == spec.node_count + 3 * (len(spec.bones) + len(spec.muscles)) + len(spec.claws)


def test_node_positions_match_the_trajectory(gait, tmp_path):
    """Positions rebuilt from the node transforms equal the trajectory's at the key times, in every mode."""
    for mode in ("keep", "separate"):
        for suffix in (".glb", ".gltf"):
            path = export_gltf(gait, tmp_path / f"clip-{mode}{suffix}", fps=FPS, root_motion=mode).path
            back = trajectory_from_gltf(path)
            np.testing.assert_allclose(back.positions, sample_positions(gait, back.times), atol=POSITION_TOLERANCE)
            np.testing.assert_allclose(back.positions, gait.positions, atol=POSITION_TOLERANCE)
            assert back.creature == gait.creature and back.metadata["test"] is True
            np.testing.assert_allclose(back.muscle_command, gait.muscle_command, atol=1e-4)
            np.testing.assert_array_equal(back.claw_grip, gait.claw_grip)


def test_strip_mode_is_the_body_relative_pose(spec, gait, tmp_path):
    """With root motion stripped, the clip shows the body in its root frame (no travel, no turning)."""
    back = trajectory_from_gltf(export_gltf(gait, tmp_path / "strip.glb", fps=FPS, root_motion="strip").path)
    facts = BodyFacts.of(gait)
    np.testing.assert_allclose(back.positions, body_pose(gait.positions, *root_motion(gait.positions, facts)),
                               atol=POSITION_TOLERANCE)


def test_tubes_span_their_nodes(spec, gait, tmp_path):
    """Every bone and muscle node maps the unit tube's ends (z = 0, z = 1) onto its two point masses."""
    path = export_gltf(gait, tmp_path / "clip.glb", fps=10).path
    gltf = load_gltf(path)
    info = gltf.extras["crawlies"]
    world = trajectory_from_gltf(path).positions
    from crawlies.render.gltf_export import _channels

    _, channels = _channels(gltf)
    for node, element in zip(info["bones"] + info["muscles"], list(spec.bones) + list(spec.muscles), strict=True):
        t, q, s = (channels[(node, p)] for p in ("translation", "rotation", "scale"))
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
        np.testing.assert_allclose(t, world[:, element.a], atol=POSITION_TOLERANCE)
        tip = t + quaternion_rotate(q, s * [0.0, 0.0, 1.0])
        np.testing.assert_allclose(tip, world[:, element.b], atol=POSITION_TOLERANCE)


def test_arc_quaternion_handles_opposite_vectors():
    """The shortest arc between opposite vectors is a half turn about a perpendicular axis."""
    u = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    for v in (-u, u[[1, 2, 0]]):
        q = arc_quaternions(u, v)
        np.testing.assert_allclose(quaternion_rotate(q, u), v, atol=1e-12)


def test_foreign_gltf_is_rejected(tmp_path):
    """A glTF file without crawlies extras is a ValueError naming the file, not a crash."""
    path = tmp_path / "foreign.gltf"
    pygltflib.GLTF2(scenes=[pygltflib.Scene(nodes=[0])], nodes=[pygltflib.Node(name="x")]).save(str(path))
    with pytest.raises(ValueError, match=r"foreign\.gltf.*not a crawlies clip"):
        trajectory_from_gltf(path)


# -- loops ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("period", "tolerance"), [(0.8, 1e-9), (1.3, 1e-9), (0.777, 1e-3)])
def test_periodic_motion_yields_its_period(spec, period, tolerance):
    """A perfectly periodic gait (travelling and turning) yields its period and a near-zero loop error."""
    window = find_loop(_motion(spec, period=period, seconds=6.0, turn=0.3))
    assert window.periodic, window.reason
    assert window.period == pytest.approx(period, abs=tolerance)
    assert window.loop_error < (1e-9 if tolerance < 1e-6 else 1e-4)
    assert window.yaw_change == pytest.approx(0.3 * period, abs=1e-6 + tolerance)
    assert np.linalg.norm(window.travel) == pytest.approx(0.25 * period, rel=0.05)


def test_aperiodic_motion_is_reported(spec):
    """Smooth random motion is reported as not periodic; a body that does not move is too."""
    rng = np.random.default_rng(1)
    t = np.arange(601) / FPS
    kernel = np.exp(-0.5 * (np.arange(-30, 31) / 10.0) ** 2)
    noise = np.stack([np.convolve(rng.normal(0, 0.05, len(t) + 60), kernel, "valid")[: len(t)]
                      for _ in range(spec.node_count * 3)], axis=1).reshape(len(t), spec.node_count, 3)
    wander = Trajectory(t, spec.rest_positions + noise, np.ones((len(t), 2)), np.zeros((len(t), 2)),
                        np.zeros((len(t), 1)), creature=spec)
    window = find_loop(wander)
    assert not window.periodic and window.periodicity > 0.3, window.summary()
    still = Trajectory(t, np.broadcast_to(spec.rest_positions, (len(t), spec.node_count, 3)), np.ones((len(t), 2)),
                       np.zeros((len(t), 2)), np.zeros((len(t), 1)), creature=spec)
    window = find_loop(still)
    assert not window.periodic and "hardly moves" in window.reason
    json.dumps(window.to_dict(), allow_nan=False)  # what a forced export stores is strict JSON


def test_transient_before_a_steady_gait_is_skipped(spec):
    """A gait that settles after a few seconds of unrelated motion still loops on its steady part."""
    steady = _motion(spec, period=0.5, seconds=8.0)
    positions = steady.positions.copy()
    early = steady.times < 4.0
    positions[early] += np.sin(7.3 * steady.times[early] ** 1.5)[:, None, None] * np.array([0.0, 0.05, 0.03])
    window = find_loop(Trajectory(steady.times, positions, steady.muscle_length, steady.muscle_command,
                                  steady.claw_grip, creature=spec))
    assert window.periodic and window.start_time >= 4.0 and window.period == pytest.approx(0.5, abs=1e-9)


def test_loop_clip_is_closed_and_stores_its_window(spec, tmp_path):
    """A loop clip's last key repeats its first (in place), root travel is its own channel, extras hold the loop."""
    gait = _motion(spec, period=0.777, seconds=6.0, turn=0.3)
    window = find_loop(gait)
    fps = 30.0
    stripped = trajectory_from_gltf(export_gltf(gait, tmp_path / "in-place.glb", fps=fps, loop=window,
                                                root_motion="strip").path)
    assert stripped.frame_count == round(window.period * fps) + 1
    assert stripped.times[-1] == pytest.approx(window.period, rel=1e-6)
    np.testing.assert_allclose(stripped.positions[-1], stripped.positions[0], atol=1e-6)

    path = export_gltf(gait, tmp_path / "loop.gltf", fps=fps, loop=window).path
    separate = trajectory_from_gltf(path)
    facts = BodyFacts.of(gait)
    t, yaw = root_motion(separate.positions, facts)
    np.testing.assert_allclose(body_pose(separate.positions, t, yaw), stripped.positions, atol=POSITION_TOLERANCE)
    np.testing.assert_allclose(t[-1] - t[0], yaw_matrices(yaw[0]) @ np.array(window.travel), atol=1e-5)
    gltf = load_gltf(path)
    stored = gltf.extras["crawlies"]["loop"]
    assert stored == gltf.animations[0].extras["loop"] == separate.metadata["clip"]["loop"]
    assert stored["loop_error"] == pytest.approx(window.loop_error) and stored["period"] == pytest.approx(window.period)
    # The clip matches the trajectory's body-relative poses over the window, up to the closing ramp.
    source = body_pose(*(lambda p: (p, *root_motion(p, facts)))(sample_positions(gait, window.start_time
                                                                                  + stripped.times)))
    np.testing.assert_allclose(stripped.positions, source, atol=window.loop_error_max * facts.body_length + 1e-5)


def test_controller_period_finds_a_period_doubled_gait(spec):
    """A gait repeating every 2 controller periods, almost every 1, loops exactly at 2·P given P (and at P without)."""
    period, seconds = 0.777, 6.0
    t = np.arange(round(seconds * FPS) + 1) / FPS
    rng = np.random.default_rng(2)
    rest = spec.rest_positions
    phase = 2.0 * np.pi * t / period
    body = (rest[None] + np.sin(phase)[:, None, None] * rng.normal(0.0, 0.03, rest.shape)
            + 0.02 * np.sin(0.5 * phase)[:, None, None] * rng.normal(0.0, 0.03, rest.shape))
    body[..., 0] += 0.2 * t[:, None]
    frames = len(t)
    gait = Trajectory(t, body, np.ones((frames, 2)), np.zeros((frames, 2)), np.zeros((frames, 1)), creature=spec)
    free = find_loop(gait)
    locked = find_loop(gait, controller_period=period)
    assert free.controller_cycles is None and free.period == pytest.approx(period, abs=0.02)
    assert locked.controller_cycles == 2 and locked.period == pytest.approx(2 * period, abs=1e-9)
    assert locked.loop_error < 1e-4 < free.loop_error
    # The reported error is the raw mismatch of the simulated poses at the seam, nothing blended.
    facts = BodyFacts.of(gait)
    ends = body_pose(*(lambda p: (p, *root_motion(p, facts)))(sample_positions(gait, np.array(
        [locked.start_time, locked.stop_time]))))
    raw = np.sqrt((((ends[1] - ends[0]) ** 2).sum(axis=-1)).mean()) / facts.body_length
    assert locked.loop_error == pytest.approx(raw, rel=1e-9, abs=1e-15)


def test_settle_skips_the_start(spec):
    """settle=S searches only t >= S; a settle as long as the trajectory is a ValueError naming it."""
    gait = _motion(spec, period=0.5, seconds=5.0)
    assert find_loop(gait, settle=2.0).start_time >= 2.0
    assert find_loop(gait, controller_period=0.5, settle=2.0).start_time >= 2.0
    with pytest.raises(ValueError, match="settle"):
        find_loop(gait, settle=5.0)
    with pytest.raises(ValueError, match="controller_period"):
        find_loop(gait, controller_period=0.0)


def test_short_trajectory_is_a_clear_error(spec):
    """A trajectory too short to hold two cycles of the shortest period is a ValueError saying so."""
    with pytest.raises(ValueError, match="too short"):
        find_loop(_motion(spec, seconds=0.4))


# -- command line and benchmark -------------------------------------------------------------------------
def test_cli_export(gait, tmp_path, capsys):
    """`crawlies export traj.npz --out clip.glb --loop` writes the clip and prints the loop window and error."""
    from crawlies.cli import main

    npz = gait.save(tmp_path / "traj.npz")
    assert main(["export", str(npz), "--out", str(tmp_path / "clip.glb"), "--loop", "--fps", "24"]) == 0
    out = capsys.readouterr().out
    assert "loop error" in out and "period" in out and (tmp_path / "clip.glb").is_file()
    assert trajectory_from_gltf(tmp_path / "clip.glb").metadata["clip"]["loop"]["periodic"] is True
    assert main(["export", str(npz), "--out", str(tmp_path / "clip.fbx")]) == 2
    assert "expected a .glb or .gltf" in capsys.readouterr().err


def test_cli_export_from_a_run_directory(tmp_path, capsys):
    """`crawlies export RUN_DIR` re-simulates the run's best.json and exports the replayed gait."""
    from crawlies import evolve, replay
    from crawlies.cli import main

    run = tmp_path / "run"
    evolve("quadruped-2d", task="walk", controller="cpg", population=4, generations=1, seconds=2.0, device="cpu",
           out=run)
    assert main(["export", str(run), "--out", str(tmp_path / "best.glb"), "--fps", "10"]) == 0
    back = trajectory_from_gltf(tmp_path / "best.glb")
    assert back.creature.name == "quadruped-2d" and back.frame_count == 21
    assert "quadruped-2d" in capsys.readouterr().out
    # --seconds re-simulates longer: the first 2 s are the evaluated motion, then the controller runs on.
    assert main(["export", str(run), "--out", str(tmp_path / "longer.glb"), "--fps", "10", "--seconds", "3"]) == 0
    longer = trajectory_from_gltf(tmp_path / "longer.glb")
    assert longer.frame_count == 31
    np.testing.assert_allclose(longer.positions[:21], back.positions, atol=POSITION_TOLERANCE)
    assert main(["export", str(run), "--out", str(tmp_path / "loop.glb"), "--loop", "--force", "--seconds", "4",
                 "--settle", "1"]) == 0
    loop = trajectory_from_gltf(tmp_path / "loop.glb").metadata["clip"]["loop"]
    assert loop["start_time"] >= 1.0 and loop["stop_time"] <= 4.0
    # A loop search re-simulates 3 × the evaluated duration by default, and knows the controller's period.
    from crawlies.commands.export import LOOP_REPLAY_FACTOR, load_gait
    from crawlies.kernels.tasks import controller_period

    traj, period = load_gait(str(run), device="cpu", loop=True)
    assert traj.times[-1] == pytest.approx(LOOP_REPLAY_FACTOR * 2.0) and LOOP_REPLAY_FACTOR > 1
    np.testing.assert_allclose(traj.positions[:201:10], back.positions, atol=POSITION_TOLERANCE)  # 2 s at 10 fps
    assert period == pytest.approx(controller_period(replay(run).program))
    capsys.readouterr()
    assert main(["export", str(run), "--out", str(tmp_path / "x.glb"), "--settle", "1"]) == 2
    assert "apply to --loop only" in capsys.readouterr().err


def test_bench_loop_smoke(capsys):
    """scripts/bench_loop.py --smoke runs end to end (random CPG and a tiny evolution) and prints its table."""
    import runpy
    import sys

    sys.path.insert(0, str(ROOT / "scripts"))  # the scripts import their siblings (bench_args) as top-level modules
    try:
        bench = runpy.run_path(str(ROOT / "scripts" / "bench_loop.py"))
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    assert bench["main"](["--smoke"]) == 0
    out = capsys.readouterr().out
    assert "| quadruped-2d | random CPG seed 0 |" in out and "gaits loop with an error below 2 %" in out
    assert f"| quadruped-2d | walk-loop{bench['LOOP_WEIGHT']:g} cpg seed 0 |" in out  # the loop-aware fitness
    assert bench["task_spec"]("walk-loop40", 20.0) == {"name": "walk", "loop_weight": 40.0}
    assert bench["task_spec"]("walk-loop", 20.0) == {"name": "walk", "loop_weight": 20.0}
    assert bench["task_spec"]("walk", 20.0) == "walk" and bench["task_label"]("walk-loop", 20.0) == "walk-loop20"
