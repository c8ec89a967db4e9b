"""The root frame of a spring-mass creature: where its body is and which way it faces, frame by frame.

A spring-mass creature has no rigid root, so its root is defined from the whole body, by a mass-weighted
fit of each frame's pose to the rest pose (weighted Procrustes).

*Root motion* (the loop finder's and the exporter's): the root translation is the centre of mass projected
on the ground, (x_com, 0, z_com), and the root yaw is the rotation about +y that best aligns the body's
horizontal footprint with the rest pose's (a weighted 2D Procrustes fit; always 0 for a 2D creature, which
cannot turn). A *body pose* is the node positions in that root frame, so it is unchanged by travel and
turning:

    p_i(t) = c(t) + R_y(ψ(t)) · b_i(t)

*Body rotation* (the gait analysis'): the full rotation R(t) minimising Σ_i m_i |R q_i − r_i(t)|², with
q_i the rest positions and r_i(t) the positions, each about its centre of mass (Kabsch 1976, weighted;
in 2D the rotation about +z in the x–y plane), decomposed into yaw ψ (about up), pitch θ (about the
body's lateral axis, nose up positive) and roll φ (about its forward axis, right side down positive):
R = A · R_y(ψ) R_z(θ) R_x(φ) · Aᵀ, where A's columns are the body's forward, up (+y) and right
(forward × up) axes at rest. Positive yaw turns left (from +x towards −z).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.trajectory import Trajectory

#: A creature's forward axis at rest unless it declares another [-].
DEFAULT_FORWARD = (1.0, 0.0, 0.0)


@dataclass(frozen=True)
class BodyFacts:
    """What the loop search needs to know about the creature.

    Attributes:
        masses: Node masses [kg], shape (N,) (ones when the creature is unknown).
        rest_positions: Rest pose [m], shape (N, 3) (the first frame when unknown).
        planar: The creature lives in the x–y plane (2D): the root never yaws.
        body_length: The unit of loop errors [m].
    """

    masses: NDArray[np.float64]
    rest_positions: NDArray[np.float64]
    planar: bool
    body_length: float

    @classmethod
    def of(cls, traj: Trajectory) -> BodyFacts:
        spec = traj.creature
        if spec is not None:
            return cls(spec.masses, spec.rest_positions, spec.dims == 2, spec.body_length)
        first = np.asarray(traj.positions[0], dtype=np.float64)
        extent = first.max(axis=0) - first.min(axis=0)
        planar = bool(np.all(np.asarray(traj.positions)[..., 2] == 0.0))
        return cls(np.ones(first.shape[0]), first, planar, float(max(extent[0], extent[2], 1e-3)))


# -- root motion -----------------------------------------------------------------------------------------
def yaw_matrices(yaw: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotations about +y by ``yaw`` [rad] (F,): R_y(ψ) = [[c, 0, s], [0, 1, 0], [−s, 0, c]], shape (F, 3, 3)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros((*yaw.shape, 3, 3))
    out[..., 0, 0], out[..., 0, 2], out[..., 1, 1], out[..., 2, 0], out[..., 2, 2] = c, s, 1.0, -s, c
    return out


def root_motion(positions: NDArray[np.float64], facts: BodyFacts) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Root translation [m] (F, 3) (ground-projected centre of mass) and unwrapped root yaw [rad] (F,).

    Args:
        positions: Node positions [m], shape (F, N, 3).
        facts: Masses, rest pose and planarity of the creature.
    """
    p = np.asarray(positions, dtype=np.float64)
    w = facts.masses / facts.masses.sum()
    com = np.einsum("n,fnk->fk", w, p)
    translation = com * np.array([1.0, 0.0, 1.0])
    if facts.planar:
        return translation, np.zeros(p.shape[0])
    rest = facts.rest_positions - w @ facts.rest_positions
    r = p - com[:, None, :]
    # argmax over ψ of Σ w (r · R_y(ψ) rest) in the x–z plane, in closed form.
    cross = np.einsum("n,fn->f", w, r[..., 0] * rest[:, 2] - r[..., 2] * rest[:, 0])
    dot = np.einsum("n,fn->f", w, r[..., 0] * rest[:, 0] + r[..., 2] * rest[:, 2])
    return translation, np.unwrap(np.arctan2(cross, dot))


def body_pose(
    positions: NDArray[np.float64], translation: NDArray[np.float64], yaw: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Node positions in the root frame, b = R_y(ψ)ᵀ (p − c) [m], shape (F, N, 3)."""
    return np.einsum("fki,fnk->fni", yaw_matrices(yaw), np.asarray(positions) - translation[:, None, :])


def checked_frames(traj: Trajectory) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The trajectory's times (F,) and positions (F, N, 3), or ``ValueError`` if it cannot be used."""
    times = np.asarray(traj.times, dtype=np.float64)
    positions = np.asarray(traj.positions, dtype=np.float64)
    name = traj.creature.name if traj.creature is not None else "trajectory"
    if traj.failed:
        raise ValueError(f"{name}: the simulation failed at step {traj.failed_step}; its frames are not a motion")
    if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[0] != times.shape[0]:
        raise ValueError(f"{name}: positions: expected shape (F={times.shape[0]}, N, 3), got {positions.shape}")
    if times.shape[0] < 2 or not np.all(np.diff(times) > 0):
        raise ValueError(f"{name}: times: expected at least 2 strictly increasing frame times")
    if not np.all(np.isfinite(positions)):
        raise ValueError(f"{name}: positions: expected finite values")
    return times, positions


def sample_positions(traj: Trajectory, times: NDArray[np.float64]) -> NDArray[np.float64]:
    """Node positions [m] at arbitrary ``times`` [s] (K,), linearly interpolated, shape (K, N, 3)."""
    t, p = checked_frames(traj)
    flat = p.reshape(p.shape[0], -1)
    out = np.stack([np.interp(times, t, flat[:, k]) for k in range(flat.shape[1])], axis=1)
    return out.reshape(len(times), *p.shape[1:])


def body_pose_at(traj: Trajectory, times: NDArray[np.float64], facts: BodyFacts) -> NDArray[np.float64]:
    """Body poses [m] (K, N, 3) at arbitrary times [s] (K,)."""
    p = sample_positions(traj, np.asarray(times, dtype=np.float64))
    return body_pose(p, *root_motion(p, facts))


# -- the body rotation ------------------------------------------------------------------------------------
def forward_axis(forward: Sequence[float] | None, *, dims: int) -> NDArray[np.float64]:
    """The rest forward axis as a horizontal unit vector, shape (3,) (``None``: :data:`DEFAULT_FORWARD`).

    Raises:
        ValueError: not three finite numbers with a horizontal part; or, for a 2D creature, not along ±x.
    """
    raw = DEFAULT_FORWARD if forward is None else forward
    try:
        f = np.array([float(c) for c in raw], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"forward: expected three numbers (x, y, z), got {forward!r}") from None
    horizontal = np.array([f[0], 0.0, f[2]]) if f.shape == (3,) else f
    if f.shape != (3,) or not np.all(np.isfinite(f)) or np.linalg.norm(horizontal) < 1e-9:
        raise ValueError(f"forward: expected three finite numbers (x, y, z) with x or z non-zero, got {forward!r}")
    if dims == 2 and f[2] != 0.0:
        raise ValueError(f"forward: a 2D creature lives in the x-y plane, so its forward axis is +x or -x; "
                         f"got {forward!r}")
    return horizontal / np.linalg.norm(horizontal)


def body_axes(forward: NDArray[np.float64]) -> NDArray[np.float64]:
    """Columns: the rest forward axis f, up (+y) and right (f × up), shape (3, 3), a proper rotation."""
    up = np.array([0.0, 1.0, 0.0])
    return np.stack([forward, up, np.cross(forward, up)], axis=1)


def euler_rotation(yaw: float, pitch: float, roll: float, *, forward: NDArray[np.float64]) -> NDArray[np.float64]:
    """R = A · R_y(ψ) R_z(θ) R_x(φ) · Aᵀ (angles [rad], A = :func:`body_axes`), shape (3, 3)."""
    c, s = math.cos(pitch), math.sin(pitch)
    pitch_m = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    c, s = math.cos(roll), math.sin(roll)
    roll_m = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    axes = body_axes(forward)
    return axes @ yaw_matrices(np.asarray(yaw, dtype=np.float64)) @ pitch_m @ roll_m @ axes.T


def fit_rotations(
    positions: NDArray[np.float64], rest: NDArray[np.float64], masses: NDArray[np.float64], *, planar: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centre of mass [m] (F, 3) and the rotation (F, 3, 3) best mapping the rest pose onto each frame's.

    R(t) = argmin over proper rotations of Σ_i m_i |R q_i − r_i(t)|², q_i = rest_i − rest COM,
    r_i = p_i(t) − COM(t): with H = Σ_i m_i q_i r_iᵀ = U S Vᵀ, R = V diag(1, 1, det(V Uᵀ)) Uᵀ (Kabsch 1976).
    A ``planar`` (2D) creature rotates about +z only: θ = atan2(Σ m (q × r)_z, Σ m q · r).

    Args:
        positions: Node positions [m], shape (F, N, 3).
        rest: Rest positions [m], shape (N, 3).
        masses: Node masses [kg], shape (N,).
        planar: The creature lives in the x–y plane.
    """
    p = np.asarray(positions, dtype=np.float64)
    w = np.asarray(masses, dtype=np.float64) / np.sum(masses)
    com = np.einsum("n,fnk->fk", w, p)
    q = rest - w @ rest
    r = p - com[:, None, :]
    if planar:
        cross = np.einsum("n,fn->f", w, q[:, 0] * r[..., 1] - q[:, 1] * r[..., 0])
        dot = np.einsum("n,fn->f", w, q[:, 0] * r[..., 0] + q[:, 1] * r[..., 1])
        theta = np.arctan2(cross, dot)
        rot = np.zeros((p.shape[0], 3, 3))
        rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = (
            np.cos(theta), -np.sin(theta), np.sin(theta), np.cos(theta), 1.0)
        return com, rot
    h = np.einsum("n,ni,fnj->fij", w, q, r)
    u, _, vt = np.linalg.svd(h)
    v = np.swapaxes(vt, -1, -2)
    d = np.sign(np.linalg.det(v @ np.swapaxes(u, -1, -2)))
    v[..., :, 2] *= np.where(d == 0.0, 1.0, d)[:, None]
    return com, v @ np.swapaxes(u, -1, -2)


def euler_angles(
    rotations: NDArray[np.float64], forward: NDArray[np.float64], *, planar: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Yaw (unwrapped), pitch and roll [rad], each shape (F,), of body rotations (F, 3, 3) (see the module).

    With B = Aᵀ R A in body axes (forward, up, right): θ = asin(B₁₀), ψ = atan2(−B₂₀, B₀₀),
    φ = atan2(−B₁₂, B₁₁); pitch in [−π/2, π/2]. A ``planar`` creature only pitches, in (−π, π]
    (it may tumble), and its yaw and roll are 0.
    """
    rot = np.asarray(rotations, dtype=np.float64)
    zero = np.zeros(rot.shape[0])
    if planar:
        theta = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
        return zero, theta * np.sign(forward[0]), zero
    axes = body_axes(forward)
    b = np.einsum("ji,fjk,kl->fil", axes, rot, axes)
    pitch = np.arcsin(np.clip(b[:, 1, 0], -1.0, 1.0))
    yaw = np.unwrap(np.arctan2(-b[:, 2, 0], b[:, 0, 0]))
    roll = np.arctan2(-b[:, 1, 2], b[:, 1, 1])
    return yaw, pitch, roll
