"""Trajectories to files: MP4 (H.264, yuv420p), GIF and PNG; contact sheets; side-by-side grids."""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.atomic import AtomicOutput, atomic_output
from crawlies.creatures.limits import LIMITS, check_number
from crawlies.creatures.spec import CreatureSpec
from crawlies.creatures.trajectory import Trajectory
from crawlies.render import overlay
from crawlies.render.camera import CameraOptions
from crawlies.render.frame import FrameRenderer
from crawlies.render.sampling import (
    FramePlan,
    caption_text,
    failure_label,
    plan_frames,
    trajectory_creature,
)

Progress = Callable[[int, int], None]
VIDEO_SUFFIXES = (".mp4", ".gif")
#: Gutter between grid cells [px] and its colour (sRGB).
GRID_GUTTER, GRID_GUTTER_RGB = 2, (0.35, 0.36, 0.40)


def _suffix(path: Path, allowed: tuple[str, ...], what: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in allowed:
        raise ValueError(f"{path}: {what}: expected a file ending in one of {list(allowed)}, got {suffix or 'none'!r}")
    return suffix


def _even(frame: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Pad odd dimensions by repeating the last row/column: H.264 in yuv420p needs even sizes."""
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


class _VideoSink:
    """Streams frames into an MP4 (through imageio-ffmpeg's bundled ffmpeg) or collects them for a GIF.

    Frames go to a temp file beside ``path``, renamed onto it when :meth:`close` finishes the file; leaving
    the ``with`` block by an exception (a failed frame, a full disk, Ctrl-C) removes the temp file instead,
    so ``path`` is never left truncated.
    """

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps = path, float(fps)
        self._gif = _suffix(path, VIDEO_SUFFIXES, "video format") == ".gif"
        self._gif_frames: list[NDArray[np.uint8]] = []
        self._encoder: Generator[None, Any, None] | None = None  # ffmpeg, started by the first frame (its size)
        self._output: AtomicOutput | None = atomic_output(path)

    def append(self, frame: NDArray[np.uint8]) -> None:
        if self._output is None:
            raise ValueError(f"{self.path}: video already closed; no frame can be appended")
        if self._gif:
            self._gif_frames.append(frame)
            return
        frame = np.ascontiguousarray(_even(frame))
        encoder = self._encoder
        if encoder is None:
            encoder = self._encoder = _start_encoder(self._output.temp, frame.shape[1], frame.shape[0], self.fps)
        encoder.send(frame)

    def close(self) -> None:
        """Finish the file and put it in place (idempotent)."""
        if self._output is None:
            return
        try:
            if self._encoder is not None:
                encoder, self._encoder = self._encoder, None
                encoder.close()  # waits for ffmpeg; raises if it failed
            elif self._gif_frames:
                import imageio.v3 as iio

                iio.imwrite(self._output.temp, np.stack(self._gif_frames), extension=".gif",
                            duration=1000.0 / self.fps, loop=0)
                self._gif_frames = []
            else:
                raise ValueError(f"{self.path}: no frames to write")
            self._output.commit()
        finally:
            self.abort()

    def abort(self) -> None:
        """Stop the encoder and remove the temp file; ``path`` keeps what it held (idempotent)."""
        encoder, self._encoder, self._gif_frames = self._encoder, None, []
        if encoder is not None:
            try:
                encoder.close()
            except Exception:  # ffmpeg's complaint about the cut-off stream: the file is discarded anyway
                pass
        if self._output is not None:
            self._output.discard()
            self._output = None

    def __enter__(self) -> _VideoSink:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _start_encoder(path: Path, width: int, height: int, fps: float) -> Generator[None, Any, None]:
    """A started imageio-ffmpeg frame generator writing H.264 (yuv420p) MP4 to ``path`` (any file name)."""
    import imageio_ffmpeg

    encoder = imageio_ffmpeg.write_frames(
        str(path),
        (width, height),
        fps=fps,
        codec="libx264",
        pix_fmt_out="yuv420p",
        quality=7,  # crf 15: crisp thin muscles and text
        macro_block_size=2,  # frames are padded to even sizes; never let ffmpeg rescale
        # -f: the temp file's name does not end in .mp4; veryfast: the encoder shares the CPU with llvmpipe
        output_params=["-preset", "veryfast", "-f", "mp4"],
        ffmpeg_log_level="error",
    )
    encoder.send(None)  # starts ffmpeg
    return encoder


def _write_png(path: Path, image: NDArray[np.uint8]) -> Path:
    import imageio.v3 as iio

    with atomic_output(path) as tmp:
        iio.imwrite(tmp, image, extension=".png")
    return path


def _draw_plan_frame(
    renderer: FrameRenderer, plan: FramePlan, k: int, traj: Trajectory, caption: str | bool | None
) -> NDArray[np.uint8]:
    return renderer.render(
        plan.positions[k],
        plan.muscle_command[k],
        plan.claw_grip[k],
        target=plan.targets[k],
        caption=caption_text(caption, traj, renderer.spec, float(plan.times[k])),
        failed=failure_label(traj),
    )


def render_trajectory(
    traj: Trajectory,
    out_path: str | Path,
    *,
    fps: float = 30,
    size: tuple[int, int] = (640, 480),
    camera: CameraOptions | None = None,
    seconds: float | None = None,
    caption: str | bool | None = None,
    shadows: bool = True,
    progress: Progress | None = None,
    creature: CreatureSpec | None = None,
) -> Path:
    """Render a trajectory to ``.mp4`` (H.264, yuv420p), ``.gif``, or ``.png`` (its last frame).

    Frames are taken from the recording every ``1 / fps`` seconds of simulated time, so the video
    plays in real time whatever the recording rate. A failed rollout renders with a red "FAILED"
    marker; frames after it blew up show its last finite pose.

    Args:
        traj: The recording (``traj.creature`` set, or pass ``creature``).
        out_path: Output file; its suffix picks the format.
        fps: Video frame rate [1/s].
        size: Frame (width, height) [px].
        camera: Camera placement (default: side view in 2D, three-quarter view in 3D, following).
        seconds: Render only the first ``seconds`` of the recording.
        caption: ``True`` for creature · task · fitness (from ``traj.metadata``) and the time; a string
            for your own first line; ``None`` for none.
        shadows: Render shadows.
        progress: Called as ``progress(done, total)`` after each frame.
        creature: The spec, when ``traj.creature`` is not set.

    Returns:
        The path written.

    Raises:
        RenderError: no OpenGL context (the message names the packages to install).
        ValueError: unknown suffix, or arrays that do not match the creature.
    """
    out = Path(out_path)
    suffix = _suffix(out, (*VIDEO_SUFFIXES, ".png"), "output format")
    check_number(fps, name="render: fps", limit=LIMITS.fps)
    spec = trajectory_creature(traj, creature)
    with FrameRenderer(spec, size=size, camera=camera, shadows=shadows) as renderer:
        plan = plan_frames(traj, spec, fps=fps, camera=renderer.camera, seconds=seconds)
        total = plan.frame_count
        if suffix == ".png":
            image = _draw_plan_frame(renderer, plan, total - 1, traj, caption)
            if progress is not None:
                progress(1, 1)
            return _write_png(out, image)
        with _VideoSink(out, fps) as sink:
            for k in range(total):
                sink.append(_draw_plan_frame(renderer, plan, k, traj, caption))
                if progress is not None:
                    progress(k + 1, total)
    return out


def render_pose(
    spec: CreatureSpec,
    out_png: str | Path,
    *,
    size: tuple[int, int] = (640, 480),
    camera: CameraOptions | None = None,
    shadows: bool = True,
    caption: str | bool | None = True,
) -> Path:
    """Render the rest pose of ``spec`` to a PNG (``caption=True`` writes its name and description)."""
    out = Path(out_png)
    _suffix(out, (".png",), "output format")
    if caption is True:
        caption = spec.name + (f"\n{spec.description}" if spec.description else "")
    with FrameRenderer(spec, size=size, camera=camera, shadows=shadows) as renderer:
        image = renderer.render(spec.rest_positions, caption=caption or None)
    return _write_png(out, image)


def _tile(cells: Sequence[NDArray[np.uint8]], columns: int, cell_size: tuple[int, int]) -> NDArray[np.uint8]:
    """Arrange equally sized cells in rows of ``columns`` with a thin gutter between them."""
    w, h = cell_size
    rows = math.ceil(len(cells) / columns)
    g = GRID_GUTTER
    sheet = np.empty((rows * h + (rows - 1) * g, columns * w + (columns - 1) * g, 3), np.uint8)
    sheet[:] = np.rint(np.asarray(GRID_GUTTER_RGB) * 255).astype(np.uint8)
    for i, cell in enumerate(cells):
        r, c = divmod(i, columns)
        sheet[r * (h + g) : r * (h + g) + h, c * (w + g) : c * (w + g) + w] = cell
    return sheet


def contact_sheet(
    traj: Trajectory,
    out_path: str | Path,
    frames: int = 8,
    *,
    columns: int | None = None,
    size: tuple[int, int] = (320, 240),
    camera: CameraOptions | None = None,
    shadows: bool = True,
    creature: CreatureSpec | None = None,
) -> Path:
    """A PNG of ``frames`` poses evenly spaced in time, each ``size`` [px] and labelled with its time."""
    if not isinstance(frames, int) or frames < 1:
        raise ValueError(f"contact_sheet: frames: expected a positive integer, got {frames!r}")
    out = Path(out_path)
    _suffix(out, (".png",), "output format")
    spec = trajectory_creature(traj, creature)
    columns = columns or min(frames, 4)
    with FrameRenderer(spec, size=size, camera=camera, shadows=shadows) as renderer:
        # The camera path is computed at video rate so the sheet frames match the video's framing.
        plan = plan_frames(traj, spec, fps=30.0, camera=renderer.camera)
        picks = np.unique(np.rint(np.linspace(0, plan.frame_count - 1, frames)).astype(int))
        cells = [
            renderer.render(
                plan.positions[k],
                plan.muscle_command[k],
                plan.claw_grip[k],
                target=plan.targets[k],
                caption=f"t = {plan.times[k]:.2f} s",
                failed=failure_label(traj),
            )
            for k in picks
        ]
    return _write_png(out, _tile(cells, columns, renderer.size))


def render_grid(
    trajs: Sequence[Trajectory],
    labels: Sequence[str],
    out_path: str | Path,
    *,
    fps: float = 30,
    cell_size: tuple[int, int] = (320, 240),
    columns: int | None = None,
    camera: CameraOptions | None = None,
    seconds: float | None = None,
    shadows: bool = True,
    progress: Progress | None = None,
) -> Path:
    """Render trajectories side by side into one ``.mp4`` or ``.gif``, each cell labelled (e.g. per optimizer).

    Cells play in step; a cell whose recording is shorter holds its last frame. Each trajectory
    must carry its creature (they may differ).
    """
    if len(trajs) == 0 or len(trajs) != len(labels):
        raise ValueError(
            f"render_grid: labels: expected one label per trajectory (>= 1), got {len(labels)} for {len(trajs)}"
        )
    out = Path(out_path)
    _suffix(out, VIDEO_SUFFIXES, "video format")
    check_number(fps, name="render_grid: fps", limit=LIMITS.fps)
    columns = columns or math.ceil(math.sqrt(len(trajs)))
    renderers: list[FrameRenderer] = []
    try:
        plans = []
        for traj in trajs:
            spec = trajectory_creature(traj, None)
            renderers.append(FrameRenderer(spec, size=cell_size, camera=camera, shadows=shadows))
            plans.append(plan_frames(traj, spec, fps=fps, camera=renderers[-1].camera, seconds=seconds))
        total = max(p.frame_count for p in plans)
        with _VideoSink(out, fps) as sink:
            for k in range(total):
                cells = []
                for renderer, plan, traj, label in zip(renderers, plans, trajs, labels, strict=True):
                    j = min(k, plan.frame_count - 1)
                    cells.append(_draw_plan_frame(renderer, plan, j, traj, None))
                    overlay.draw_caption(cells[-1], f"{label}\nt = {plan.times[j]:.2f} s")
                sink.append(_tile(cells, columns, renderers[0].size))
                if progress is not None:
                    progress(k + 1, total)
    finally:
        for renderer in renderers:
            renderer.close()
    return out
