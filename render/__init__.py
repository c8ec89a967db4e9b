"""crawlies.render: trajectories → pyrender scenes → MP4 / GIF / PNG, headless (EGL by default).

Importing this package is cheap: pyrender and OpenGL load on the first frame rendered.

Public API:
    render_trajectory(traj, out_path, *, fps, size, camera, seconds, caption, shadows, progress, creature)
    render_grid(trajs, labels, out_path, *, fps, cell_size, columns, camera, seconds, shadows, progress)
    contact_sheet(traj, out_path, frames=8, *, columns, size, camera, shadows, creature)
    render_pose(spec, out_png, *, size, camera, shadows, caption)
    FrameRenderer(spec, *, size, camera, shadows): .render(positions, ...) -> RGB array, .project(points)
    CameraOptions, RenderError, install_hint()
"""

from crawlies.render.camera import CameraOptions, project_points
from crawlies.render.context import EGL_PACKAGES, RenderError, install_hint
from crawlies.render.frame import FrameRenderer
from crawlies.render.video import contact_sheet, render_grid, render_pose, render_trajectory

__all__ = [
    "EGL_PACKAGES",
    "CameraOptions",
    "FrameRenderer",
    "RenderError",
    "contact_sheet",
    "install_hint",
    "project_points",
    "render_grid",
    "render_pose",
    "render_trajectory",
]
