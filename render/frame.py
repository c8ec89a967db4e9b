"""One offscreen renderer for one creature: pose in, RGB frame out."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.limits import LIMITS, InputLimitError
from crawlies.creatures.spec import CreatureSpec
from crawlies.render import overlay
from crawlies.render.camera import CameraOptions, look_at, orbit_offset, project_points
from crawlies.render.context import RenderError, load_backend, open_offscreen
from crawlies.render.scene import CreatureScene


class FrameRenderer:
    """Renders poses of ``spec`` to RGB frames; holds one OpenGL context until :meth:`close`.

    Build it once per video: the scene's meshes are uploaded once and each :meth:`render` only
    moves instances. Usable as a context manager.

    Args:
        spec: The creature.
        size: Frame (width, height) [px].
        camera: Camera options (defaults per creature, see :class:`CameraOptions`).
        shadows: Render the directional light's shadows (about 1.4× the cost).

    Raises:
        RenderError: no OpenGL context can be made (the message names the packages to install).
    """

    def __init__(
        self,
        spec: CreatureSpec,
        *,
        size: tuple[int, int] = (640, 480),
        camera: CameraOptions | None = None,
        shadows: bool = True,
    ) -> None:
        width, height = (int(v) for v in size)
        if not (16 <= width <= LIMITS.image_side and 16 <= height <= LIMITS.image_side):
            raise InputLimitError(f"FrameRenderer: size: expected (width, height) in [16, {LIMITS.image_side}] px "
                                  f"(the limit), got {size!r}")
        self.spec = spec
        self.size = (width, height)
        self.camera = (camera or CameraOptions()).resolved(spec)
        self.shadows = bool(shadows)
        self._offscreen = None
        backend = load_backend()
        self._flags = backend.RenderFlags.SHADOWS_DIRECTIONAL if shadows else backend.RenderFlags.NONE
        self._offscreen = open_offscreen(width, height)
        self._scene = CreatureScene(backend, spec, yfov=self.camera.yfov)
        self._masses = spec.masses
        self._rest_height = float(spec.rest_com[1])
        #: Camera-to-world pose (4, 4) of the most recent frame (before any: the rest pose's view).
        self.camera_pose = self._camera_pose(self.default_target(spec.rest_positions))

    def _camera_pose(self, target: NDArray[np.float64]) -> NDArray[np.float64]:
        return look_at(target + orbit_offset(self.camera), target)

    def default_target(self, positions: NDArray[np.float64]) -> NDArray[np.float64]:
        """Look-at point [m] for a pose without a follow path: its COM, at least half the rest COM height."""
        com = (positions * self._masses[:, None]).sum(axis=0) / self._masses.sum()
        com[1] = max(com[1], 0.5 * self._rest_height)
        return com

    def render(
        self,
        positions: NDArray[np.float64],
        muscle_command: NDArray[np.float64] | None = None,
        claw_grip: NDArray[np.float64] | None = None,
        *,
        target: NDArray[np.float64] | None = None,
        caption: str | None = None,
        failed: str | None = None,
        distance_labels: bool = True,
    ) -> NDArray[np.uint8]:
        """Render one pose; return the frame (height, width, 3) uint8.

        Args:
            positions: Node positions [m], shape (N, 3); must be finite.
            muscle_command: Muscle commands in [−1, 1], shape (M,); None draws all relaxed.
            claw_grip: 1 where a claw grips, shape (C,); None draws all open.
            target: Camera look-at point [m], (3,); default :meth:`default_target`.
            caption: Text drawn at the top left (newlines allowed).
            failed: If given, the frame gets the red failure marker with this label.
            distance_labels: Write "N m" above the metre posts.
        """
        if self._offscreen is None:
            raise RuntimeError("FrameRenderer.render: the renderer was closed")
        p = np.asarray(positions, dtype=np.float64).reshape(self.spec.node_count, 3)
        if not np.isfinite(p).all():
            raise ValueError("FrameRenderer.render: positions: expected finite values (clip failed frames first)")
        look = self.default_target(p) if target is None else np.asarray(target, dtype=np.float64)
        self.camera_pose = self._camera_pose(look)
        scene = self._scene
        scene.scene.set_pose(scene.camera_node, self.camera_pose)
        scene.update(p, muscle_command, claw_grip)
        self._offscreen.shadow_focus = scene.bounding_sphere(p)
        try:
            color, _ = self._offscreen.render(scene.scene, flags=self._flags)
        except Exception as exc:  # an OpenGL error mid-video: report it as a render failure
            raise RenderError(f"crawlies.render: rendering a frame failed: {type(exc).__name__}: {exc}") from exc
        if distance_labels:
            tops, xs = scene.post_tops()
            overlay.draw_distance_labels(color, self.project(tops), xs)
        if caption:
            overlay.draw_caption(color, caption)
        if failed:
            overlay.draw_failed(color, failed)
        return color

    @property
    def gl_device(self) -> str:
        """The OpenGL renderer and version strings, e.g. "llvmpipe (LLVM 15.0.6, 256 bits), 4.5 (Core Profile) Mesa"."""
        if self._offscreen is None:
            raise RuntimeError("FrameRenderer.gl_device: the renderer was closed")
        return self._offscreen.gl_device()

    def project(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Pixel (column, row) of world points [m] (n, 3) through the most recent frame's camera."""
        return project_points(points, self.camera_pose, self.camera.yfov, self.size)

    def close(self) -> None:
        """Release the OpenGL context (idempotent)."""
        if self._offscreen is not None:
            self._offscreen.delete()
            self._offscreen = None

    def __enter__(self) -> FrameRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: OpenGL may already be gone
            pass
