"""The renderer: outputs decode to the right frames, creatures appear where the camera projects them,
colours encode muscle commands and claw grips, failures render with a marker, and a missing OpenGL
stack fails with the packages to install. Renders are small (≤ 320 × 240) to keep the suite fast.

Golden frames live in tests/golden/ and are regenerated only with CRAWLIES_REGEN_GOLDEN=1.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import crawlies
from crawlies.creatures.trajectory import Trajectory

GOLDEN = Path(__file__).parent / "golden"
REPO = Path(__file__).resolve().parents[1]


def _creature_2d():
    """A flat frame in the x–y plane: a bone on top, a horizontal muscle below, a claw on one foot."""
    b = crawlies.CreatureBuilder(dims=2, name="test-frame-2d")
    a = b.node((-0.3, 0.35))
    c = b.node((0.3, 0.35))
    d = b.node((-0.3, 0.06))
    e = b.node((0.3, 0.06))
    b.bone(a, c)
    b.bone(a, d)
    b.bone(c, e)
    b.muscle(d, e)
    b.muscle(a, e)
    b.claw(e, 10.0)
    return b.build()


def _creature_3d():
    """A table-shaped 3D creature: four body nodes, four feet on muscles, two clawed feet."""
    b = crawlies.CreatureBuilder(dims=3, name="test-table-3d")
    body = [b.node((x, 0.35, z)) for x in (-0.3, 0.3) for z in (-0.2, 0.2)]
    feet = [b.node((x, 0.05, 1.2 * z), mass=0.3) for x in (-0.3, 0.3) for z in (-0.2, 0.2)]
    for i in range(4):
        for j in range(i + 1, 4):
            b.bone(body[i], body[j])
    for k, foot in enumerate(feet):
        b.muscle(body[k], foot)
        b.muscle(body[(k + 1) % 4], foot)
    b.claw(feet[0], 20.0)
    b.claw(feet[3], 20.0)
    return b.build()


def _walk(spec, seconds: float = 1.0, rate: float = 100.0, speed: float = 0.5) -> Trajectory:
    """Nodes translating along +x at ``speed`` [m/s], muscles oscillating, claws alternating."""
    t = np.arange(round(seconds * rate) + 1) / rate
    pos = np.repeat(spec.rest_positions[None], len(t), axis=0)
    pos[:, :, 0] += speed * t[:, None]
    m, c = len(spec.muscles), len(spec.claws)
    command = np.sin(2 * np.pi * t[:, None] + np.arange(m)[None, :])
    grip = (np.sin(2 * np.pi * t[:, None] + np.pi * np.arange(c)[None, :]) > 0).astype(float)
    return Trajectory(t, pos, 1.0 + 0.2 * command, command, grip, creature=spec, metadata={"task": "walk"})


@pytest.fixture(scope="module")
def spec2d():
    """The 2D test creature."""
    return _creature_2d()


@pytest.fixture(scope="module")
def spec3d():
    """The 3D test creature."""
    return _creature_3d()


@pytest.fixture(scope="module")
def side_renderer(spec2d):
    """A shadowless 320 × 240 renderer of the 2D creature (side view)."""
    from crawlies.render import FrameRenderer

    with FrameRenderer(spec2d, size=(320, 240), shadows=False) as renderer:
        yield renderer


def _decode(path: Path) -> list[np.ndarray]:
    import imageio.v2 as imageio

    with imageio.get_reader(str(path)) as reader:
        return [np.asarray(f) for f in reader]


def _pixel(image: np.ndarray, colrow: np.ndarray) -> np.ndarray:
    col, row = (round(float(v)) for v in colrow)
    return image[row, col].astype(int)


def _background(image: np.ndarray) -> np.ndarray:
    return image[2, image.shape[1] // 2].astype(int)


def test_import_is_lazy():
    """Importing crawlies.render loads neither pyrender nor OpenGL."""
    code = "import sys, crawlies.render; print(any(m in sys.modules for m in ('pyrender', 'OpenGL')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_sample_indices_follow_time():
    """Video frames are taken every 1/fps seconds of recorded time, whatever the recording rate."""
    from crawlies.render.sampling import sample_indices

    times = np.arange(1001) * 1e-3  # 1 s at 1 kHz
    rel, idx = sample_indices(times, 30)
    assert len(rel) == 31
    np.testing.assert_allclose(times[idx], rel, atol=1e-3)
    rel, idx = sample_indices(times, 30, seconds=0.5)
    assert len(rel) == 16 and idx[-1] == 500


def test_failed_frames_clip_to_last_finite_pose(spec2d):
    """NaN or exploded positions after a failure are replaced by the last finite frame."""
    from crawlies.render.camera import CameraOptions
    from crawlies.render.sampling import plan_frames

    traj = _walk(spec2d)
    pos = traj.positions.copy()
    pos[60:] = np.nan
    pos[40, 0, 1] = 1e9
    bad = Trajectory(traj.times, pos, traj.muscle_length, traj.muscle_command, traj.claw_grip, failed=True,
                     creature=spec2d)
    plan = plan_frames(bad, spec2d, fps=10, camera=CameraOptions().resolved(spec2d))
    assert np.isfinite(plan.positions).all()
    assert plan.source[4] == 39 and plan.source[-1] == 59


def test_camera_follow_is_smooth():
    """The follow target is smooth, never overshoots, has no lag on steady motion, and is rigid with smoothing=0."""
    from crawlies.render.camera import CameraOptions, follow_targets

    com = np.zeros((60, 3))
    com[30:, 0] = 1.0
    smooth = follow_targets(com, 1 / 30, CameraOptions(smoothing=0.5), rest_height=0.0)
    assert np.all(np.diff(smooth[:, 0]) >= 0) and smooth[:, 0].min() >= 0.0 and smooth[:, 0].max() <= 1.0
    assert 0.0 < smooth[29, 0] < smooth[30, 0] < 1.0  # a step is eased in on both sides
    ramp = np.zeros((300, 3))
    ramp[:, 0] = np.linspace(0.0, 30.0, 300)  # 3 m/s: a causal filter would trail by 1.5 m
    follow = follow_targets(ramp, 1 / 30, CameraOptions(smoothing=0.5), rest_height=0.0)
    np.testing.assert_allclose(follow[100:-100, 0], ramp[100:-100, 0], atol=5e-3)  # away from the ends
    rigid = follow_targets(com, 1 / 30, CameraOptions(smoothing=0.0), rest_height=0.0)
    np.testing.assert_array_equal(rigid, com)


def test_camera_options_reject_bad_values():
    """CameraOptions names the field and the expected range of a bad value."""
    from crawlies.render import CameraOptions

    with pytest.raises(ValueError, match="distance"):
        CameraOptions(distance=-1.0)
    with pytest.raises(ValueError, match="elevation"):
        CameraOptions(elevation=95.0)


def test_mp4_decodes_to_expected_frames(spec3d, tmp_path):
    """A 1 s recording at 100 Hz rendered at 10 fps decodes to 11 frames of the requested size, not blank."""
    from crawlies.render import render_trajectory

    seen = []
    out = render_trajectory(_walk(spec3d), tmp_path / "walk.mp4", fps=10, size=(160, 120), caption=True,
                            progress=lambda done, total: seen.append((done, total)))
    frames = _decode(out)
    assert len(frames) == 11 and frames[0].shape == (120, 160, 3)
    assert seen[-1] == (11, 11)
    for frame in (frames[0], frames[-1]):
        assert frame.std() > 10  # ground pattern, creature and caption, not a flat fill
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1  # the creature moved


def test_odd_sizes_are_padded_for_h264(spec2d, tmp_path):
    """MP4 frames of odd size are padded to even (yuv420p) instead of failing."""
    from crawlies.render import render_trajectory

    frames = _decode(render_trajectory(_walk(spec2d, 0.2), tmp_path / "odd.mp4", fps=10, size=(101, 75)))
    assert len(frames) == 3 and frames[0].shape == (76, 102, 3)


def test_gif_and_png_outputs(spec2d, tmp_path):
    """GIF holds one frame per video frame; PNG is the last frame; unknown suffixes are refused."""
    import imageio.v3 as iio

    from crawlies.render import render_trajectory

    traj = _walk(spec2d, 0.4)
    gif = iio.imread(render_trajectory(traj, tmp_path / "walk.gif", fps=10, size=(80, 60)), index=None)
    assert gif.shape[:3] == (5, 60, 80)
    png = iio.imread(render_trajectory(traj, tmp_path / "last.png", size=(80, 60)))
    assert png.shape == (60, 80, 3)
    with pytest.raises(ValueError, match=r"\.avi"):
        render_trajectory(traj, tmp_path / "walk.avi")


def test_nodes_appear_where_the_camera_projects_them(side_renderer, spec2d):
    """At each node's projected pixel the frame shows the node (dark) or claw (orange), not background or ground."""
    image = side_renderer.render(spec2d.rest_positions)
    pixels = side_renderer.project(spec2d.rest_positions)
    background = _background(image)
    claw_nodes = {c.node for c in spec2d.claws}
    for i, px in enumerate(pixels):
        rgb = _pixel(image, px)
        assert np.abs(rgb - background).max() > 60
        if i in claw_nodes:
            assert rgb[0] > rgb[2] + 80  # orange
        else:
            assert rgb.max() < 110  # the dark node material, far from the light ground
    ground = side_renderer.project(np.array([[0.5, 0.0, 0.6]]))[0]
    assert _pixel(image, ground).min() > 150


def test_muscle_colour_follows_command(side_renderer, spec2d):
    """A contracted muscle is drawn red, a relaxed one grey and an extended one blue."""
    rest = spec2d.rest_positions
    m = spec2d.muscles[0]
    colours = {}
    for u in (-1.0, 0.0, 1.0):
        image = side_renderer.render(rest, np.full(len(spec2d.muscles), u))
        mid = side_renderer.project((0.5 * (rest[m.a] + rest[m.b]))[None])[0]
        colours[u] = _pixel(image, mid)
    red, grey, blue = colours[-1.0], colours[0.0], colours[1.0]
    assert red[0] > red[1] + 60 and red[0] > red[2] + 60
    assert blue[2] > blue[0] + 60
    assert np.ptp(grey) < 30


def test_gripping_claw_is_brighter_and_larger(side_renderer, spec2d):
    """A gripping claw turns from orange to bright yellow and covers more pixels."""
    rest = spec2d.rest_positions
    claw = spec2d.claws[0].node
    open_img = side_renderer.render(rest, claw_grip=np.zeros(1))
    grip_img = side_renderer.render(rest, claw_grip=np.ones(1))
    centre = side_renderer.project(rest[claw][None])[0]

    def claw_pixels(image):
        col, row = (round(float(v)) for v in centre)
        patch = image[row - 15 : row + 16, col - 15 : col + 16].astype(int)
        return patch, ((patch[..., 0] > 180) & (patch[..., 2] < 90)).sum()

    open_rgb, grip_rgb = _pixel(open_img, centre), _pixel(grip_img, centre)
    assert grip_rgb[1] > open_rgb[1] + 50  # orange → yellow
    assert claw_pixels(grip_img)[1] > 1.3 * claw_pixels(open_img)[1]


def test_golden_frame(spec3d):
    """A fixed 3D pose with shadows matches the stored golden frame (llvmpipe-tolerant)."""
    import imageio.v3 as iio

    from crawlies.render import FrameRenderer

    rest = spec3d.rest_positions
    command = np.linspace(-1.0, 1.0, len(spec3d.muscles))
    with FrameRenderer(spec3d, size=(160, 120), shadows=True) as renderer:
        image = renderer.render(rest, command, np.array([1.0, 0.0]), caption="golden")
    path = GOLDEN / "render_table_3d.png"
    if os.environ.get("CRAWLIES_REGEN_GOLDEN") == "1":
        GOLDEN.mkdir(exist_ok=True)
        iio.imwrite(path, image)
    golden = iio.imread(path).astype(int)
    diff = np.abs(image.astype(int) - golden)
    assert diff.mean() < 3.0, f"mean abs difference {diff.mean():.2f}/255 against {path.name}"
    # Structure: no part moved or changed colour (a muscle drawn blue instead of red changes ~0.2 %).
    assert (diff.max(axis=2) > 60).mean() < 0.001


def test_failed_trajectory_renders_with_marker(spec3d, tmp_path):
    """A failed rollout with NaN positions renders every frame, with a red FAILED banner and border."""
    from crawlies.render import render_trajectory

    traj = _walk(spec3d)
    pos = traj.positions.copy()
    pos[50:] = np.nan
    failed = Trajectory(traj.times, pos, traj.muscle_length, traj.muscle_command, traj.claw_grip, failed=True,
                        failed_step=500, creature=spec3d)
    frames = _decode(render_trajectory(failed, tmp_path / "failed.mp4", fps=10, size=(160, 120)))
    assert len(frames) == 11
    last = frames[-1].astype(int)
    border = last[60, 0]
    assert border[0] > 150 and border[1] < 90 and border[2] < 90
    banner = last[4:20, 80:155]
    reds = (banner[..., 0] > 150) & (banner[..., 1] < 100) & (banner[..., 2] < 100)
    assert reds.mean() > 0.2


def test_contact_sheet_and_grid(spec2d, spec3d, tmp_path):
    """The contact sheet tiles the requested poses; the grid video holds one labelled cell per trajectory."""
    import imageio.v3 as iio

    from crawlies.render import contact_sheet, render_grid
    from crawlies.render.video import GRID_GUTTER

    sheet = iio.imread(contact_sheet(_walk(spec2d), tmp_path / "sheet.png", frames=4, columns=2, size=(80, 60)))
    assert sheet.shape == (2 * 60 + GRID_GUTTER, 2 * 80 + GRID_GUTTER, 3)
    out = render_grid([_walk(spec2d, 0.5), _walk(spec3d, 0.3)], ["GA", "CMA-ES"], tmp_path / "grid.mp4", fps=10,
                      cell_size=(80, 60))
    frames = _decode(out)
    assert len(frames) == 6 and frames[0].shape == (60, 2 * 80 + GRID_GUTTER, 3)
    with pytest.raises(ValueError, match="label"):
        render_grid([_walk(spec2d)], ["a", "b"], tmp_path / "bad.mp4")


def test_render_pose_png(spec3d, tmp_path):
    """render_pose writes the rest pose as a PNG of the requested size."""
    import imageio.v3 as iio

    from crawlies.render import render_pose

    image = iio.imread(render_pose(spec3d, tmp_path / "pose.png", size=(120, 90)))
    assert image.shape == (90, 120, 3) and image.std() > 10


def test_closing_one_renderer_keeps_others_working(spec2d):
    """Closing a renderer leaves other live renderers working (pyrender's EGL teardown would break them)."""
    from crawlies.render import FrameRenderer

    first = FrameRenderer(spec2d, size=(64, 48), shadows=False)
    with FrameRenderer(spec2d, size=(64, 48), shadows=False) as second:
        first.render(spec2d.rest_positions)
        first.close()
        assert second.render(spec2d.rest_positions).std() > 5


def test_missing_opengl_raises_render_error(spec2d, monkeypatch):
    """Without an OpenGL context, or without the libraries, RenderError names the Debian packages."""
    from crawlies.render import EGL_PACKAGES, FrameRenderer, RenderError
    from crawlies.render.context import load_backend

    backend = load_backend()

    class NoContext:
        def __init__(self, *args, **kwargs):
            raise RuntimeError("eglInitialize failed (simulated)")

    monkeypatch.setattr(backend, "Offscreen", NoContext)
    with pytest.raises(RenderError) as info:
        FrameRenderer(spec2d, size=(64, 48))
    assert all(p in str(info.value) for p in EGL_PACKAGES)
    assert "apt-get install" in str(info.value)

    monkeypatch.setitem(sys.modules, "crawlies.render._backend", None)  # the import itself fails
    monkeypatch.delattr("crawlies.render._backend", raising=False)
    with pytest.raises(RenderError, match="libgl1-mesa-dri"):
        load_backend()


def test_bench_render_smoke():
    """scripts/bench_render.py --smoke runs and prints its table."""
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "bench_render.py"), "--smoke"], capture_output=True,
                         text=True, timeout=120, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert "| on |" in out.stdout and "| off |" in out.stdout


def test_install_system_deps_is_idempotent():
    """scripts/install_system_deps.sh exits 0 and stays quiet when the libraries are already installed."""
    out = subprocess.run(["bash", str(REPO / "scripts" / "install_system_deps.sh")], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0
    assert out.stderr == ""


def test_an_old_pyopengl_on_python_312_is_a_clear_error_not_a_ctypes_traceback():
    """PyOpenGL < 3.1.7 cannot render on Python >= 3.12: the check names the version and the fix; newer
    PyOpenGL, or Python 3.11, passes."""
    from crawlies.render import RenderError
    from crawlies.render.context import check_pyopengl

    with pytest.raises(RenderError, match=r"PyOpenGL 3\.1\.0 cannot render on Python 3\.12 .*PyOpenGL>=3\.1\.7"):
        check_pyopengl("3.1.0", (3, 12, 1))
    with pytest.raises(RenderError, match=r"Python 3\.13 "):
        check_pyopengl("3.1.6", (3, 13, 0))
    check_pyopengl("3.1.0", (3, 11, 7))
    check_pyopengl("3.1.7", (3, 12, 1))
    check_pyopengl("3.1.10", (3, 13, 0))
    check_pyopengl("4.0.0", (3, 12, 1))
