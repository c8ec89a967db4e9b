"""Unit meshes, their placement on the CPU, and the ground texture (NumPy only; no OpenGL here).

Every creature part is a copy of one unit mesh: nodes and claws are unit spheres scaled by their
radius; bones and muscles are unit tubes (radius 1, from z = 0 to z = 1) stretched from one node to
the other. A tube's open ends sit inside its nodes' spheres, so a bone reads as a capsule. The
``*_vertices`` functions place many copies at once (vectorised), for the renderer's single
per-frame vertex upload.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class MeshArrays:
    """Vertex data of one triangle mesh.

    Attributes:
        positions: Vertex positions, shape (v, 3), float32.
        normals: Unit vertex normals, shape (v, 3), float32.
        indices: Triangle vertex indices, shape (t, 3), uint32.
        texcoords: Texture coordinates, shape (v, 2), float32, or None.
    """

    positions: NDArray[np.float32]
    normals: NDArray[np.float32]
    indices: NDArray[np.uint32]
    texcoords: NDArray[np.float32] | None = None


def unit_sphere(rings: int = 10, segments: int = 16) -> MeshArrays:
    """A latitude–longitude sphere of radius 1 centred at the origin."""
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    pos = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a = (i * (segments + 1) + j).ravel()
    b, c, d = a + segments + 1, a + 1, a + segments + 2
    tris = np.concatenate([np.c_[a, c, b], np.c_[c, d, b]])
    # The pole rows are degenerate quads; dropping zero-area triangles keeps the mesh clean.
    area = np.linalg.norm(np.cross(pos[tris[:, 1]] - pos[tris[:, 0]], pos[tris[:, 2]] - pos[tris[:, 0]]), axis=1)
    tris = tris[area > 1e-9]
    return MeshArrays(pos.astype(np.float32), pos.astype(np.float32), tris.astype(np.uint32))


def unit_tube(segments: int = 12) -> MeshArrays:
    """An open cylinder of radius 1 along +z from z = 0 to z = 1, normals pointing outwards."""
    phi = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    ring = np.c_[np.cos(phi), np.sin(phi), np.zeros_like(phi)]
    pos = np.concatenate([ring, ring + np.array([0.0, 0.0, 1.0])])
    normals = np.concatenate([ring, ring])
    k = np.arange(segments)
    n = segments + 1
    tris = np.concatenate([np.c_[k, k + 1, k + n], np.c_[k + 1, k + n + 1, k + n]])
    return MeshArrays(pos.astype(np.float32), normals.astype(np.float32), tris.astype(np.uint32))


def unit_box() -> MeshArrays:
    """A box from (-0.5, 0, -0.5) to (0.5, 1, 0.5) with flat face normals (a tick post when scaled)."""
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u, v = np.roll(np.eye(3), 1, axis=0)[axis] * 0.5, np.roll(np.eye(3), 2, axis=0)[axis] * 0.5
            if sign > 0:  # u × v = -n as rolled; swap so every face winds counter-clockwise outside
                u, v = v, u
            c = n * 0.5
            faces.append((np.array([c - u - v, c + u - v, c + u + v, c - u + v]), n))
    pos = np.concatenate([f[0] for f in faces]) + np.array([0.0, 0.5, 0.0])
    normals = np.repeat([f[1] for f in faces], 4, axis=0)
    base = np.arange(6)[:, None] * 4
    tris = np.concatenate([base + np.array([0, 1, 2]), base + np.array([0, 2, 3])])
    return MeshArrays(pos.astype(np.float32), normals.astype(np.float32), tris.astype(np.uint32))


def ground_quad(half_size: float, period: tuple[float, float]) -> MeshArrays:
    """A horizontal square at y = 0 of side 2 × ``half_size`` [m], texture repeating every ``period`` [m] (x, z)."""
    h = float(half_size)
    pos = np.array([[-h, 0.0, -h], [h, 0.0, -h], [h, 0.0, h], [-h, 0.0, h]])
    uv = np.c_[pos[:, 0] / period[0], -pos[:, 2] / period[1]]
    normals = np.tile([0.0, 1.0, 0.0], (4, 1))
    tris = np.array([[0, 2, 1], [0, 3, 2]])
    return MeshArrays(pos.astype(np.float32), normals.astype(np.float32), tris.astype(np.uint32), uv.astype(np.float32))


def ground_texture(
    *,
    pixels_per_metre: int = 128,
    tile: float = 0.5,
    light: tuple[float, float, float] = (0.86, 0.87, 0.86),
    dark: tuple[float, float, float] = (0.78, 0.79, 0.78),
    line: tuple[float, float, float] = (0.45, 0.46, 0.48),
    bold_every: int = 5,
) -> NDArray[np.uint8]:
    """The ground pattern over one period: ``bold_every`` metres in x by 1 m in z, RGB uint8 (rows = z).

    A checker of ``tile`` squares, a dark line across x at every metre and a wider one every
    ``bold_every`` metres, so distance can be read off the floor.
    """
    ppm = int(pixels_per_metre)
    width, height = bold_every * ppm, ppm
    x = (np.arange(width) + 0.5) / ppm
    z = (np.arange(height) + 0.5) / ppm
    checker = ((np.floor(x / tile)[None, :] + np.floor(z / tile)[:, None]) % 2).astype(bool)
    img = np.where(checker[..., None], np.array(dark), np.array(light))
    dist = np.abs(x - np.round(x))  # distance to the nearest whole metre [m]
    img[:, dist < 0.012] = line
    img[:, np.abs(x - np.round(x / bold_every) * bold_every) < 0.025] = np.array(line) * 0.7
    return np.round(img * 255).astype(np.uint8)


def sphere_vertices(
    template: MeshArrays, centres: NDArray[np.float64], radii: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float32]]:
    """Positions and normals (n × v, 3) of unit-sphere ``template`` copies at ``centres`` [m] (n, 3), radii [m] (n,)."""
    pos = template.positions[None, :, :] * np.asarray(radii, dtype=np.float64)[:, None, None] + centres[:, None, :]
    normals = np.broadcast_to(template.normals, pos.shape)
    return pos.reshape(-1, 3), normals.reshape(-1, 3)


def segment_frames(a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Orthonormal frames (n, 3, 3), columns (u, v, d) with d along a→b, and lengths [m] (n,) of segments a→b."""
    axis = np.asarray(b, dtype=np.float64) - a
    length = np.linalg.norm(axis, axis=1)
    safe = np.where(length > 1e-9, length, 1.0)
    d = np.where(length[:, None] > 1e-9, axis / safe[:, None], [0.0, 1.0, 0.0])
    # Any unit vector not parallel to d seeds the perpendicular pair.
    helper = np.where(np.abs(d[:, 1:2]) < 0.9, [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
    u = np.cross(helper, d)
    u /= np.linalg.norm(u, axis=1)[:, None]
    v = np.cross(d, u)
    return np.stack([u, v, d], axis=2), length


def tube_vertices(
    template: MeshArrays, a: NDArray[np.float64], b: NDArray[np.float64], radii: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Positions and normals (n × v, 3) of ``template`` (a unit tube) stretched from ``a`` to ``b`` [m] (n, 3)."""
    frames, length = segment_frames(a, b)
    r = np.asarray(radii, dtype=np.float64)
    scale = np.stack([r, r, length], axis=1)  # (n, 3): radius across, length along
    local = template.positions[None, :, :] * scale[:, None, :]
    pos = np.einsum("nij,nvj->nvi", frames, local) + np.asarray(a, dtype=np.float64)[:, None, :]
    normals = np.einsum("nij,vj->nvi", frames, template.normals)
    return pos.reshape(-1, 3), normals.reshape(-1, 3)


def repeat_indices(template: MeshArrays, count: int, first_vertex: int = 0) -> NDArray[np.uint32]:
    """Triangle indices (count × t, 3) of ``count`` consecutive copies of ``template`` from ``first_vertex``."""
    v = len(template.positions)
    offsets = first_vertex + v * np.arange(count, dtype=np.int64)
    return (template.indices[None, :, :].astype(np.int64) + offsets[:, None, None]).reshape(-1, 3).astype(np.uint32)


def box_vertices(
    template: MeshArrays, bases: NDArray[np.float64], size: tuple[float, float, float]
) -> tuple[NDArray[np.float64], NDArray[np.float32]]:
    """Positions and normals (n × 24, 3) of :func:`unit_box` copies scaled to ``size`` [m] at ``bases`` [m] (n, 3)."""
    pos = template.positions[None, :, :] * np.asarray(size)[None, None, :] + bases[:, None, :]
    return pos.reshape(-1, 3), np.broadcast_to(template.normals, pos.shape).reshape(-1, 3)
