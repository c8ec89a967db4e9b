"""The pyrender scene of one creature: built once; per frame only the creature's vertex data changes.

The scene holds three meshes, so each pass costs three draw calls whatever the creature's size:

- the **ground**, one textured quad at y = 0 whose pattern (0.5 m checker, a dark line every metre,
  a wider one every 5 m) repeats every 5 m × 1 m;
- the **markers**, static: a tick post at every whole metre along x (behind the creature) and a
  short start line at x = 0;
- the **creature**, one mesh with per-vertex colour: node spheres (radius = node radius), bones as
  pale tubes, muscles as thinner tubes coloured by command (red contracted, grey relaxed, blue
  extended), claws as orange spheres that turn bright yellow and larger while gripping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import CreatureSpec
from crawlies.render import geometry
from crawlies.render.camera import ZFAR, ZNEAR, look_at


@dataclass(frozen=True)
class Palette:
    """Scene colours, sRGB in [0, 1]."""

    background: tuple[float, float, float] = (0.93, 0.95, 0.98)
    node: tuple[float, float, float] = (0.20, 0.22, 0.26)
    bone: tuple[float, float, float] = (0.93, 0.89, 0.80)
    muscle_contracted: tuple[float, float, float] = (0.86, 0.16, 0.12)
    muscle_relaxed: tuple[float, float, float] = (0.62, 0.62, 0.64)
    muscle_extended: tuple[float, float, float] = (0.15, 0.38, 0.88)
    claw_open: tuple[float, float, float] = (0.90, 0.42, 0.06)
    claw_grip: tuple[float, float, float] = (1.00, 0.85, 0.15)
    start_line: tuple[float, float, float] = (0.10, 0.55, 0.55)
    post: tuple[float, float, float] = (0.40, 0.42, 0.46)


PALETTE = Palette()
#: Pattern period of the ground texture [m] in x and z.
GROUND_PERIOD = (5.0, 1.0)
#: Half the side of the ground square [m]; beyond the camera's far plane it is never seen ending.
GROUND_HALF_SIZE = ZFAR
#: Tick posts stand at every whole metre of x in [-POST_RANGE, POST_RANGE] [m].
POST_RANGE = 100
POST_SIZE = (0.02, 0.12, 0.02)
#: Claw sphere radius relative to its node's: open, gripping.
CLAW_SCALE = (1.2, 1.6)
#: Side of the directional light's shadow map [texels]; it spans only the creature's bounding sphere.
SHADOW_MAP_SIZE = 1024
#: Bone and muscle tube radius relative to the smaller of their two nodes' radii.
BONE_RADIUS, MUSCLE_RADIUS = 0.45, 0.28


def srgb_to_linear(rgb) -> NDArray[np.float64]:
    """Linear-light values of sRGB colour components (pyrender's shader works in linear light)."""
    c = np.asarray(rgb, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def muscle_colours(command: NDArray[np.float64], palette: Palette = PALETTE) -> NDArray[np.float64]:
    """sRGB colour (M, 3) of muscles with commands (M,) in [−1, 1]: red ← grey → blue; NaN is relaxed."""
    u = np.nan_to_num(np.clip(np.asarray(command, dtype=np.float64), -1.0, 1.0), nan=0.0)[:, None]
    relaxed = np.asarray(palette.muscle_relaxed)
    towards = np.where(u < 0, np.asarray(palette.muscle_contracted), np.asarray(palette.muscle_extended))
    return relaxed + np.abs(u) * (towards - relaxed)


def _rgba(rgb) -> NDArray[np.float64]:
    return np.append(srgb_to_linear(rgb), 1.0)


def _material(backend, *, roughness: float, texture=None):
    # Colour comes from the vertices (or the texture); the material only sets the surface finish.
    return backend.pyrender.MetallicRoughnessMaterial(
        baseColorFactor=(1.0, 1.0, 1.0, 1.0), metallicFactor=0.0, roughnessFactor=roughness, baseColorTexture=texture
    )


class CreatureScene:
    """A pyrender scene for ``spec``; call :meth:`update` per frame, then render :attr:`scene`.

    Args:
        backend: The module returned by :func:`crawlies.render.context.load_backend`.
        spec: The creature.
        yfov: Vertical field of view of the camera [deg].
        palette: Colours.
    """

    def __init__(self, backend, spec: CreatureSpec, *, yfov: float, palette: Palette = PALETTE) -> None:
        pr = backend.pyrender
        self.spec = spec
        self.palette = palette
        self.scene = pr.Scene(bg_color=(*palette.background, 1.0), ambient_light=(0.30, 0.30, 0.32))
        rest_z = spec.rest_positions[:, 2]
        #: z of the row of tick posts [m]: behind the creature as seen from the default cameras.
        self.post_z = float(rest_z.min() - 0.4 - 2.0 * max(n.radius for n in spec.nodes))
        self._add_ground(backend)
        self._add_markers(backend)
        self._layout_creature()
        pos, nrm, colours = self._creature_vertices(spec.rest_positions, None, None)
        self.creature = backend.DynamicPrimitive(
            positions=pos.astype(np.float32),
            normals=nrm.astype(np.float32),
            color_0=colours.astype(np.float32),
            indices=self._indices,
            material=_material(backend, roughness=0.5),
        )
        self.creature_mesh_node = self.scene.add(pr.Mesh(primitives=[self.creature]))

        self.light = pr.DirectionalLight(color=(1.0, 0.98, 0.95), intensity=3.2)
        self.light.shadow_texture = backend.shadow_texture(SHADOW_MAP_SIZE)
        light_dir = np.array([-0.35, -1.0, -0.55])
        self.scene.add(self.light, pose=look_at(-light_dir, np.zeros(3)))
        self.camera = pr.PerspectiveCamera(yfov=np.radians(yfov), znear=ZNEAR, zfar=ZFAR)
        self.camera_node = self.scene.add(self.camera, pose=np.eye(4))

    # -- static meshes ----------------------------------------------------------------------------------
    def _add_ground(self, backend) -> None:
        pr = backend.pyrender
        ground = geometry.ground_quad(GROUND_HALF_SIZE, GROUND_PERIOD)
        texture = pr.Texture(source=geometry.ground_texture(), source_channels="RGB")
        prim = pr.Primitive(
            positions=ground.positions,
            normals=ground.normals,
            texcoord_0=ground.texcoords,
            indices=ground.indices,
            material=_material(backend, roughness=0.9, texture=texture),
        )
        self.scene.add(pr.Mesh(primitives=[prim]))

    def _add_markers(self, backend) -> None:
        pr = backend.pyrender
        box = geometry.unit_box()
        xs = np.arange(-POST_RANGE, POST_RANGE + 1, dtype=np.float64)
        bases = np.c_[xs, np.zeros_like(xs), np.full_like(xs, self.post_z)]
        post_pos, post_n = geometry.box_vertices(box, bases, POST_SIZE)
        # The start line: a 2 cm wide, 3 mm high (enough not to z-fight) strip at x = 0, from the posts
        # to as far in front of the creature; longer, it cuts across the whole picture.
        line_pos, line_n = geometry.box_vertices(box, np.zeros((1, 3)), (0.02, 0.003, 2.0 * abs(self.post_z)))
        colours = np.r_[np.tile(_rgba(self.palette.post), (len(post_pos), 1)),
                        np.tile(_rgba(self.palette.start_line), (len(line_pos), 1))]
        prim = pr.Primitive(
            positions=np.r_[post_pos, line_pos].astype(np.float32),
            normals=np.r_[post_n, line_n].astype(np.float32),
            color_0=colours.astype(np.float32),
            indices=geometry.repeat_indices(box, len(xs) + 1),
            material=_material(backend, roughness=0.8),
        )
        self.scene.add(pr.Mesh(primitives=[prim]))
        self._post_tops = np.c_[xs, np.full_like(xs, POST_SIZE[1]), np.full_like(xs, self.post_z)]

    def post_tops(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World positions [m] (k, 3) of the tick-post tops and their x [m] (k,), for distance labels."""
        return self._post_tops, self._post_tops[:, 0]

    # -- the creature -----------------------------------------------------------------------------------
    def _layout_creature(self) -> None:
        """Fix the creature mesh's vertex layout: node spheres, claw spheres, bone tubes, muscle tubes."""
        spec = self.spec
        self._sphere, self._tube = geometry.unit_sphere(8, 12), geometry.unit_tube(8)
        self._radii = np.array([n.radius for n in spec.nodes])
        self._claw_nodes = np.array([c.node for c in spec.claws], dtype=np.int64)
        self._body_nodes = np.setdiff1d(np.arange(spec.node_count), self._claw_nodes)
        self._bone_ends = np.array([(b.a, b.b) for b in spec.bones], dtype=np.int64).reshape(-1, 2)
        self._muscle_ends = np.array([(m.a, m.b) for m in spec.muscles], dtype=np.int64).reshape(-1, 2)
        self._bone_radii = BONE_RADIUS * self._radii[self._bone_ends].min(axis=1)
        self._muscle_radii = MUSCLE_RADIUS * self._radii[self._muscle_ends].min(axis=1)
        counts = [
            (self._sphere, len(self._body_nodes)),
            (self._sphere, len(self._claw_nodes)),
            (self._tube, len(self._bone_ends)),
            (self._tube, len(self._muscle_ends)),
        ]
        indices, starts, first = [], [], 0
        for template, n in counts:
            starts.append(first)
            indices.append(geometry.repeat_indices(template, n, first))
            first += n * len(template.positions)
        starts.append(first)
        self._starts = starts  # vertex offset of each part family, then the total
        self._vertex_count = first
        self._indices = np.concatenate(indices)
        colours = np.ones((first, 4))
        s = starts
        colours[s[0] : s[1]] = _rgba(self.palette.node)
        colours[s[2] : s[3]] = _rgba(self.palette.bone)
        self._colours = colours
        self._claw_rgba = (_rgba(self.palette.claw_open), _rgba(self.palette.claw_grip))

    def update(
        self,
        positions: NDArray[np.float64],
        muscle_command: NDArray[np.float64] | None = None,
        claw_grip: NDArray[np.float64] | None = None,
    ) -> None:
        """Pose the creature: node positions [m] (N, 3), muscle commands in [−1, 1] (M,), claw grips 0/1 (C,)."""
        self.creature.set_vertex_data(*self._creature_vertices(positions, muscle_command, claw_grip))

    def _creature_vertices(self, positions, muscle_command, claw_grip):
        p = np.asarray(positions, dtype=np.float64)
        r, s = self._radii, self._starts
        pos = np.empty((self._vertex_count, 3))
        nrm = np.empty((self._vertex_count, 3))
        colours = self._colours
        body = self._body_nodes
        pos[s[0] : s[1]], nrm[s[0] : s[1]] = geometry.sphere_vertices(self._sphere, p[body], r[body])
        if len(self._claw_nodes):
            claws = self._claw_nodes
            grip = np.zeros(len(claws)) if claw_grip is None else np.nan_to_num(np.asarray(claw_grip, float))
            closed = grip > 0.5
            scale = np.where(closed, CLAW_SCALE[1], CLAW_SCALE[0])
            pos[s[1] : s[2]], nrm[s[1] : s[2]] = geometry.sphere_vertices(self._sphere, p[claws], scale * r[claws])
            per_claw = np.where(closed[:, None], self._claw_rgba[1], self._claw_rgba[0])
            colours[s[1] : s[2]] = np.repeat(per_claw, len(self._sphere.positions), axis=0)
        if len(self._bone_ends):
            e = self._bone_ends
            bones = geometry.tube_vertices(self._tube, p[e[:, 0]], p[e[:, 1]], self._bone_radii)
            pos[s[2] : s[3]], nrm[s[2] : s[3]] = bones
        if len(self._muscle_ends):
            e = self._muscle_ends
            u = np.zeros(len(e)) if muscle_command is None else np.asarray(muscle_command, dtype=np.float64)
            # A contracted muscle is drawn a little thicker and an extended one thinner, as real muscle bulges.
            radii = self._muscle_radii * (1.0 - 0.25 * np.nan_to_num(np.clip(u, -1.0, 1.0)))
            pos[s[3] : s[4]], nrm[s[3] : s[4]] = geometry.tube_vertices(self._tube, p[e[:, 0]], p[e[:, 1]], radii)
            rgba = np.c_[srgb_to_linear(muscle_colours(u, self.palette)), np.ones(len(e))]
            colours[s[3] : s[4]] = np.repeat(rgba, len(self._tube.positions), axis=0)
        return pos, nrm, colours

    def bounding_sphere(self, positions: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        """Centre [m] (3,) and radius [m] of a sphere holding every node of ``positions`` (N, 3)."""
        lo, hi = positions.min(axis=0), positions.max(axis=0)
        centre = 0.5 * (lo + hi)
        return centre, float(0.5 * np.linalg.norm(hi - lo) + CLAW_SCALE[1] * self._radii.max())
