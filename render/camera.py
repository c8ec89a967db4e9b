"""Camera placement: options, a smoothed follow path, and the pinhole projection the renderer uses.

Conventions: world y is up, the ground is y = 0 and creatures walk mostly along +x. The camera looks
at a *target* from ``distance`` metres away, at ``azimuth`` degrees around the y axis (0 = on the +z
side looking towards −z, the side view of a 2D creature in the x–y plane; positive swings the camera
towards +x) and ``elevation`` degrees above the horizontal. pyrender cameras look down their local −z
with local +y up, the OpenGL convention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import CreatureSpec

#: Near and far clipping distances of the perspective camera [m].
ZNEAR, ZFAR = 0.05, 100.0


@dataclass(frozen=True)
class CameraOptions:
    """Where the camera sits and how it follows the creature; ``None`` fields take per-creature defaults.

    Attributes:
        azimuth: Angle around the y axis [deg]; default 0 (side view) for 2D, 35 for 3D.
        elevation: Angle above the horizontal [deg]; default 8 for 2D, 25 for 3D.
        distance: Camera–target distance [m]; default from the creature's size.
        follow: Track the creature's centre of mass; otherwise look at ``target`` (or the first COM).
        smoothing: Time constant of the exponential follow filter [s]; 0 follows rigidly.
        target: Fixed look-at point [m] (x, y, z) when ``follow`` is False.
        yfov: Vertical field of view [deg].
    """

    azimuth: float | None = None
    elevation: float | None = None
    distance: float | None = None
    follow: bool = True
    smoothing: float = 0.6
    target: tuple[float, float, float] | None = None
    yfov: float = 40.0

    def __post_init__(self) -> None:
        if self.distance is not None and not self.distance > 0:
            raise ValueError(f"CameraOptions: distance: expected a positive number [m], got {self.distance!r}")
        if not self.smoothing >= 0:
            raise ValueError(f"CameraOptions: smoothing: expected a time constant >= 0 [s], got {self.smoothing!r}")
        if not 1.0 <= self.yfov <= 150.0:
            raise ValueError(f"CameraOptions: yfov: expected degrees in [1, 150], got {self.yfov!r}")
        if self.elevation is not None and not -89.0 <= self.elevation <= 89.0:
            raise ValueError(f"CameraOptions: elevation: expected degrees in [-89, 89], got {self.elevation!r}")

    def resolved(self, spec: CreatureSpec) -> CameraOptions:
        """These options with every ``None`` replaced by the default for ``spec``."""
        side = spec.dims == 2
        extent = _creature_extent(spec)
        distance = self.distance
        if distance is None:
            # Frame about 2.2 body sizes vertically: the creature fills roughly half the picture's height.
            distance = max(1.0, 2.2 * extent / (2.0 * math.tan(math.radians(self.yfov) / 2.0)))
        return replace(
            self,
            azimuth=(0.0 if side else 35.0) if self.azimuth is None else self.azimuth,
            elevation=(8.0 if side else 25.0) if self.elevation is None else self.elevation,
            distance=distance,
        )


def _creature_extent(spec: CreatureSpec) -> float:
    """Largest rest-pose extent over x, y and z [m], including node radii."""
    p = spec.rest_positions
    r = max(n.radius for n in spec.nodes)
    return float(max((p.max(axis=0) - p.min(axis=0)).max() + 2 * r, 0.1))


def look_at(eye: NDArray[np.float64], target: NDArray[np.float64]) -> NDArray[np.float64]:
    """Camera-to-world pose (4, 4) of a camera at ``eye`` [m] looking at ``target`` [m], y up."""
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    up = np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking straight up or down
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, true_up, -forward, eye
    return pose


def orbit_offset(options: CameraOptions) -> NDArray[np.float64]:
    """Eye position relative to the target [m], shape (3,), for resolved ``options``."""
    azimuth, elevation, distance = options.azimuth, options.elevation, options.distance
    if azimuth is None or elevation is None or distance is None:
        raise ValueError("orbit_offset: expected resolved CameraOptions (CameraOptions.resolved), got None fields")
    az, el = math.radians(azimuth), math.radians(elevation)
    return distance * np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])


def follow_targets(
    com: NDArray[np.float64], dt: float, options: CameraOptions, *, rest_height: float
) -> NDArray[np.float64]:
    """Look-at points [m], shape (F, 3), for video frames ``dt`` [s] apart with centre of mass ``com`` (F, 3).

    Following runs a first-order (exponential) filter with time constant ``options.smoothing`` forwards
    and then backwards over the clip (zero phase): the camera is smooth yet never lags behind a fast
    creature, which a causal filter would by speed × time constant — out of frame for a quick hopper.
    The look-at height is the filtered COM height, never below ``rest_height`` / 2, so a creature lying
    flat still sits above the frame's lower edge.
    """
    com = np.asarray(com, dtype=np.float64)
    if not options.follow:
        point = np.asarray(options.target if options.target is not None else com[0], dtype=np.float64)
        return np.broadcast_to(point, com.shape).copy()
    alpha = 1.0 if options.smoothing == 0 else 1.0 - math.exp(-dt / options.smoothing)
    out = np.empty_like(com)
    state = com[0].copy()
    for k, c in enumerate(com):
        state += alpha * (c - state)
        out[k] = state
    state = com[-1].copy()  # (not out[-1], which trails: starting at the true end leaves no transient)
    for k in range(len(out) - 1, -1, -1):
        state += alpha * (out[k] - state)
        out[k] = state
    out[:, 1] = np.maximum(out[:, 1], 0.5 * rest_height)
    return out


def projection_matrix(yfov_deg: float, width: int, height: int, znear: float, zfar: float) -> NDArray[np.float64]:
    """OpenGL perspective projection (4, 4), identical to ``pyrender.PerspectiveCamera``'s."""
    aspect = width / height
    t = math.tan(math.radians(yfov_deg) / 2.0)
    p = np.zeros((4, 4))
    p[0, 0] = 1.0 / (aspect * t)
    p[1, 1] = 1.0 / t
    p[2, 2] = (zfar + znear) / (znear - zfar)
    p[2, 3] = 2.0 * zfar * znear / (znear - zfar)
    p[3, 2] = -1.0
    return p


def project_points(
    points: NDArray[np.float64], camera_pose: NDArray[np.float64], yfov_deg: float, size: tuple[int, int]
) -> NDArray[np.float64]:
    """Pixel coordinates (column, row) of world ``points`` [m] (n, 3); rows count down from the top.

    Points behind the camera get NaN.
    """
    width, height = size
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    view = np.linalg.inv(camera_pose)
    cam = pts @ view[:3, :3].T + view[:3, 3]
    proj = projection_matrix(yfov_deg, width, height, ZNEAR, ZFAR)
    clip = np.c_[cam, np.ones(len(cam))] @ proj.T
    with np.errstate(divide="ignore", invalid="ignore"):
        ndc = clip[:, :2] / clip[:, 3:4]
    ndc[cam[:, 2] >= 0] = np.nan
    col = (ndc[:, 0] + 1.0) * 0.5 * width
    row = (1.0 - ndc[:, 1]) * 0.5 * height
    return np.c_[col, row]
