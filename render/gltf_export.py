"""glTF 2.0 export of a trajectory (whole, or one loop cycle), and reading such a clip back.

Layout: one scene root node (the creature's *root*, carrying travel and turning when root motion is
separated) whose children are one node per point mass (a sphere), one per bone and one per muscle (a
tube). Every child is animated by its own translation (and, for tubes, rotation and scale) channels;
all channels share one key-time accessor and interpolate linearly. A tube node's local +z runs from its
first node to its second and its scale is (r, r, length), so bones may stretch a little and muscles a
lot without any skinning. Claw spheres also scale (step interpolation) while they grip, as in the
renderer.

Why not a skinned mesh: a creature's bones, muscles and angular springs form a graph with cycles (a
truss), not a joint tree, so there is no natural skeleton to skin onto; a segment stretched along its
axis would need animated joint scale anyway; and node animation imports into every engine as plain
animated objects, with no inverse bind matrices or weights to get wrong.

Everything needed to rebuild the trajectory is stored in the top-level ``extras["crawlies"]``: the
creature spec, which glTF node is which element, the muscle commands and claw grips per key, the
root-motion mode and, for a loop clip, the loop window and its error (also in the animation's
``extras["loop"]``). Colours are the renderer's palette (linear-light base colours).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pygltflib
from numpy.typing import NDArray

from crawlies.creatures.atomic import atomic_output
from crawlies.creatures.limits import LIMITS, check_number
from crawlies.creatures.loop import LoopWindow
from crawlies.creatures.spec import Bone, CreatureSpec, Muscle
from crawlies.creatures.trajectory import Trajectory
from crawlies.render import geometry
from crawlies.render.loop import ClipSamples, clip_samples
from crawlies.render.scene import BONE_RADIUS, CLAW_SCALE, MUSCLE_RADIUS, PALETTE, srgb_to_linear

CLIP_FORMAT_VERSION = 1
SUFFIXES = (".glb", ".gltf")
_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ExportSummary:
    """What :func:`export_gltf` wrote.

    Attributes:
        path: The file.
        key_count: Keyframes per channel.
        duration: Clip length [s].
        fps: Effective key rate [1/s] ((key_count - 1) / duration; a loop clip's differs slightly from the
            requested rate so that its last key lands on the seam).
        node_count: glTF nodes (root + point masses + bones + muscles).
        root_motion: ``"keep"``, ``"separate"`` or ``"strip"``.
        loop: The loop window of a loop clip, else None.
    """

    path: Path
    key_count: int
    duration: float
    fps: float
    node_count: int
    root_motion: str
    loop: LoopWindow | None


# -- quaternions (x, y, z, w), as glTF stores them -------------------------------------------------------
def arc_quaternions(u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Shortest-arc rotations taking unit vectors u to v, shape (..., 4); a half turn about an axis ⟂ u
    when v = −u."""
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    w = 1.0 + np.einsum("...i,...i->...", u, v)
    xyz = np.cross(u, v)
    opposite = w < 1e-9
    if np.any(opposite):
        helper = np.where(np.abs(u[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        axis = np.cross(u, helper)
        xyz = np.where(opposite[..., None], axis / np.linalg.norm(axis, axis=-1, keepdims=True), xyz)
        w = np.where(opposite, 0.0, w)
    q = np.concatenate([xyz, w[..., None]], axis=-1)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quaternion_multiply(q: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Hamilton product q ⊗ r (rotate by r, then by q), shape (..., 4)."""
    qv, qw, rv, rw = q[..., :3], q[..., 3:], r[..., :3], r[..., 3:]
    xyz = qw * rv + rw * qv + np.cross(qv, rv)
    w = qw * rw - np.einsum("...i,...i->...", qv, rv)[..., None]
    return np.concatenate([xyz, w], axis=-1)


def quaternion_rotate(q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """v rotated by unit quaternions q, shape (..., 3)."""
    qv, qw = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(qv, v)
    return v + qw * t + np.cross(qv, t)


def yaw_quaternions(yaw: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotations about +y by ``yaw`` [rad] (K,), shape (K, 4)."""
    half = 0.5 * np.asarray(yaw, dtype=np.float64)
    zero = np.zeros_like(half)
    return np.stack([zero, np.sin(half), zero, np.cos(half)], axis=-1)


def _continuous(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Flip signs so consecutive keys lie in one hemisphere (linear interpolation takes the short way)."""
    q = q.copy()
    for k in range(1, len(q)):
        if np.dot(q[k], q[k - 1]) < 0.0:
            q[k] = -q[k]
    return q


def segment_transforms(a: NDArray[np.float64], b: NDArray[np.float64], rest_direction: NDArray[np.float64],
                       radius: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Translation (K, 3), rotation (K, 4) and scale (K, 3) putting the unit tube (+z, 0..1) from a to b.

    The rotation is the shortest arc from the segment's rest direction composed with a fixed rotation
    from +z to it, so it is continuous (and periodic when the motion is) whatever the segment's heading.
    """
    axis = b - a
    length = np.linalg.norm(axis, axis=-1)
    direction = axis / np.maximum(length, 1e-12)[:, None]
    rest = np.asarray(rest_direction, dtype=np.float64) / np.linalg.norm(rest_direction)
    rotation = quaternion_multiply(arc_quaternions(rest[None, :], direction), arc_quaternions(_Z, rest)[None, :])
    scale = np.stack([np.full_like(length, radius), np.full_like(length, radius), length], axis=-1)
    return a, _continuous(rotation), scale


# -- the binary buffer -----------------------------------------------------------------------------------
class _Buffer:
    """Accumulates typed arrays in one binary buffer, one bufferView and accessor each, 4-byte aligned."""

    _TYPES: ClassVar[dict[int, str]] = {1: pygltflib.SCALAR, 2: pygltflib.VEC2, 3: pygltflib.VEC3, 4: pygltflib.VEC4}

    def __init__(self, gltf: pygltflib.GLTF2) -> None:
        self.gltf = gltf
        self.data = bytearray()

    def add(self, array, *, target: int | None = None, bounds: bool = False, name: str | None = None) -> int:
        array = np.ascontiguousarray(array)
        integer = array.dtype.kind in "ui"
        array = array.astype(np.uint32 if integer else np.float32)
        width = 1 if array.ndim == 1 else array.shape[1]
        self.data += b"\0" * (-len(self.data) % 4)
        self.gltf.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(self.data),
                                                          byteLength=array.nbytes, target=target))
        self.data += array.tobytes()
        flat = array.reshape(array.shape[0], -1)
        self.gltf.accessors.append(pygltflib.Accessor(
            bufferView=len(self.gltf.bufferViews) - 1,
            componentType=pygltflib.UNSIGNED_INT if integer else pygltflib.FLOAT,
            count=int(array.shape[0]),
            type=self._TYPES[width],
            min=[int(v) if integer else float(v) for v in flat.min(axis=0)] if bounds else None,
            max=[int(v) if integer else float(v) for v in flat.max(axis=0)] if bounds else None,
            name=name,
        ))
        return len(self.gltf.accessors) - 1

    def finish(self) -> None:
        self.data += b"\0" * (-len(self.data) % 4)
        self.gltf.buffers = [pygltflib.Buffer(byteLength=len(self.data))]
        self.gltf.set_binary_blob(bytes(self.data))


# -- building the file -----------------------------------------------------------------------------------
def _parts(spec: CreatureSpec) -> tuple[str, ...]:
    """The part kinds the creature has (so that no material or mesh goes unused)."""
    present = {"node": len(spec.claws) < spec.node_count, "claw": bool(spec.claws), "bone": bool(spec.bones),
               "muscle": bool(spec.muscles)}
    return tuple(part for part, used in present.items() if used)


def _materials(gltf: pygltflib.GLTF2, parts: tuple[str, ...]) -> dict[str, int]:
    colours = {"node": PALETTE.node, "bone": PALETTE.bone, "muscle": PALETTE.muscle_relaxed,
               "claw": PALETTE.claw_open}
    roughness = {"node": 0.6, "bone": 0.7, "muscle": 0.5, "claw": 0.4}
    out = {}
    for name in parts:
        rgb = colours[name]
        gltf.materials.append(pygltflib.Material(
            name=name,
            pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
                baseColorFactor=[*(float(c) for c in srgb_to_linear(rgb)), 1.0],
                metallicFactor=0.0, roughnessFactor=roughness[name]),
        ))
        out[name] = len(gltf.materials) - 1
    return out


_SHAPES = {"node": "sphere", "claw": "sphere", "bone": "tube", "muscle": "tube"}


def _meshes(gltf: pygltflib.GLTF2, buffer: _Buffer, materials: dict[str, int]) -> dict[str, int]:
    """One mesh per part kind, sharing two vertex sets: the unit sphere and the unit tube."""
    shapes: dict[str, Callable[[], geometry.MeshArrays]] = {"sphere": geometry.unit_sphere, "tube": geometry.unit_tube}
    attributes = {}
    for shape in sorted({_SHAPES[part] for part in materials}):
        mesh = shapes[shape]()
        attributes[shape] = (
            pygltflib.Attributes(
                POSITION=buffer.add(mesh.positions, target=pygltflib.ARRAY_BUFFER, bounds=True),
                NORMAL=buffer.add(mesh.normals, target=pygltflib.ARRAY_BUFFER),
            ),
            buffer.add(mesh.indices.reshape(-1), target=pygltflib.ELEMENT_ARRAY_BUFFER),
        )
    out = {}
    for part in materials:
        attrs, indices = attributes[_SHAPES[part]]
        gltf.meshes.append(pygltflib.Mesh(name=part, primitives=[
            pygltflib.Primitive(attributes=attrs, indices=indices, material=materials[part])]))
        out[part] = len(gltf.meshes) - 1
    return out


def _segments(spec: CreatureSpec) -> list[tuple[str, int, int, float, str]]:
    """(kind, a, b, tube radius [m], node name) for every bone, then every muscle."""
    radii = np.array([n.radius for n in spec.nodes])
    out = []
    groups: tuple[tuple[str, Sequence[Bone | Muscle], float], ...] = (
        ("bone", spec.bones, BONE_RADIUS), ("muscle", spec.muscles, MUSCLE_RADIUS))
    for kind, items, scale in groups:
        for k, s in enumerate(items):
            name = s.name if isinstance(s, Muscle) else None  # bones have no names
            label = f"{kind} {k}" + (f" {name}" if name else "") + f" ({s.a}-{s.b})"
            out.append((kind, s.a, s.b, float(scale * min(radii[s.a], radii[s.b])), label))
    return out


class _Animator:
    """Adds channels to one animation, all keyed at one shared time accessor."""

    def __init__(self, gltf: pygltflib.GLTF2, buffer: _Buffer, times: NDArray[np.float64], name: str) -> None:
        self.gltf, self.buffer = gltf, buffer
        self.input = buffer.add(times, bounds=True, name="key times")
        self.animation = pygltflib.Animation(name=name, samplers=[], channels=[])
        gltf.animations.append(self.animation)

    def channel(self, node: int, path: str, values: NDArray[np.float64], *, interpolation: str = "LINEAR") -> None:
        output = self.buffer.add(values)
        self.animation.samplers.append(pygltflib.AnimationSampler(input=self.input, output=output,
                                                                  interpolation=interpolation))
        self.animation.channels.append(pygltflib.AnimationChannel(
            sampler=len(self.animation.samplers) - 1, target=pygltflib.AnimationChannelTarget(node=node, path=path)))


def _add_node(gltf: pygltflib.GLTF2, root: pygltflib.Node, **fields) -> int:
    gltf.nodes.append(pygltflib.Node(**fields))
    root.children.append(len(gltf.nodes) - 1)
    return len(gltf.nodes) - 1


def build_gltf(traj: Trajectory, *, fps: float = 30.0, loop: LoopWindow | None = None,
               root_motion: str | None = None) -> pygltflib.GLTF2:
    """The glTF document of ``traj`` (see the module docstring); :func:`export_gltf` writes it.

    Args:
        traj: A recorded rollout with its creature.
        fps: Key rate [1/s].
        loop: Export only this loop window (from :func:`~crawlies.creatures.loop.find_loop`), closed so that
            it loops seamlessly.
        root_motion: ``"keep"`` (world positions on the parts), ``"separate"`` (travel and turning on the
            root node), or ``"strip"`` (in place); default ``"separate"`` for a loop, else ``"keep"``.
    """
    spec = traj.creature
    name = f"{spec.name} loop" if spec is not None and loop is not None else f"{spec.name if spec else ''} gait"
    return build_motion_set([MotionClip(name, traj, loop)], fps=fps, root_motion=root_motion)


@dataclass(frozen=True, eq=False)
class MotionClip:
    """One named animation of a motion set: a trajectory and, for a looping clip, its loop window."""

    name: str
    trajectory: Trajectory
    loop: LoopWindow | None = None


def build_motion_set(clips: Sequence[MotionClip], *, fps: float = 30.0,
                     root_motion: str | None = None) -> pygltflib.GLTF2:
    """One glTF document holding every clip as a named animation of the same nodes (glTF allows several per
    file; an engine lists them by name). The scene, its rest transforms and ``extras["crawlies"]`` come from the
    first clip; every clip must be of the same creature. See :func:`build_gltf` for ``fps`` and ``root_motion``
    (the default is decided per clip: ``"separate"`` for a loop, else ``"keep"``)."""
    if not clips:
        raise ValueError("export: expected at least one clip, got none")
    spec = clips[0].trajectory.creature
    if spec is None:
        raise ValueError("export: the trajectory has no creature spec (save it from simulate, or replay the run)")
    from crawlies.creatures.format import spec_to_dict

    if any(c.trajectory.creature is None or spec_to_dict(c.trajectory.creature) != spec_to_dict(spec)
           for c in clips[1:]):
        raise ValueError("export: every clip of a motion set must be of the same creature")
    if len({c.name for c in clips}) != len(clips):
        raise ValueError(f"export: clip names must differ, got {[c.name for c in clips]}")
    check_number(fps, name="export: fps", limit=LIMITS.fps)  # before clip_samples allocates duration × fps keys
    modes = [root_motion or ("separate" if c.loop is not None else "keep") for c in clips]
    samples = [clip_samples(c.trajectory, fps=fps, root_motion_mode=m, window=c.loop)
               for c, m in zip(clips, modes, strict=True)]
    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0", generator=f"crawlies {_version()} with pygltflib"))
    buffer = _Buffer(gltf)
    meshes = _meshes(gltf, buffer, _materials(gltf, _parts(spec)))
    node_indices, segment_indices = _scene_nodes(gltf, spec, samples[0], meshes)
    for clip, sample, mode in zip(clips, samples, modes, strict=True):
        animator = _Animator(gltf, buffer, sample.times, clip.name)
        _animate(animator, clip.trajectory, sample, mode, node_indices, segment_indices)
        animator.animation.extras = {"root_motion": mode} | ({"loop": clip.loop.to_dict()} if clip.loop else {})
    buffer.finish()
    first, mode = clips[0], modes[0]
    # A small summary on the scene too: DCC tools show scene extras as custom properties.
    gltf.scenes[0].extras = {"crawlies_root_motion": mode, "crawlies_creature": spec.name}
    if first.loop is not None:
        gltf.scenes[0].extras |= {"crawlies_loop_error": first.loop.loop_error, "crawlies_loop_period":
                                  first.loop.period, "crawlies_loop_start_time": first.loop.start_time}
    gltf.extras = {"crawlies": _extras(first.trajectory, spec, samples[0], mode, fps, first.loop, node_indices,
                                       segment_indices)}
    if len(clips) > 1:
        gltf.extras["crawlies"]["clips"] = [c.name for c in clips]
    return gltf


def _scene_nodes(gltf: pygltflib.GLTF2, spec: CreatureSpec, clip: ClipSamples,
                 meshes: dict[str, int]) -> tuple[list[int], dict[str, list[int]]]:
    """The root node, one node per point mass and one per bone and muscle, posed at ``clip``'s first key."""
    root_q = yaw_quaternions(clip.root_yaw)
    gltf.nodes.append(pygltflib.Node(name=spec.name, translation=clip.root_translation[0].tolist(),
                                     rotation=root_q[0].tolist(), children=[]))
    root = gltf.nodes[0]
    gltf.scenes = [pygltflib.Scene(name=spec.name, nodes=[0])]
    gltf.scene = 0
    claw_of = {c.node: k for k, c in enumerate(spec.claws)}
    node_indices = []
    for i, node in enumerate(spec.nodes):
        claw = claw_of.get(i)
        radius = node.radius * (CLAW_SCALE[0] if claw is not None else 1.0)
        label = f"node {i}" + (f" {node.name}" if node.name else "") + (f" claw {claw}" if claw is not None else "")
        node_indices.append(_add_node(gltf, root, name=label, mesh=meshes["claw" if claw is not None else "node"],
                                      translation=clip.body[0, i].tolist(), scale=[radius] * 3))
    rest = spec.rest_positions
    segment_indices: dict[str, list[int]] = {"bone": [], "muscle": []}
    for kind, a, b, radius, label in _segments(spec):
        t, r, s = segment_transforms(clip.body[:1, a], clip.body[:1, b], rest[b] - rest[a], radius)
        segment_indices[kind].append(_add_node(gltf, root, name=label, mesh=meshes[kind], translation=t[0].tolist(),
                                               rotation=r[0].tolist(), scale=s[0].tolist()))
    return node_indices, segment_indices


def _animate(animator: _Animator, traj: Trajectory, clip: ClipSamples, mode: str, node_indices: list[int],
             segment_indices: dict[str, list[int]]) -> None:
    """Every channel of one clip: the root (when root motion is separate), the point masses, the segments."""
    spec = traj.creature
    assert spec is not None  # checked by build_motion_set
    if mode == "separate":
        animator.channel(0, "translation", clip.root_translation)
        animator.channel(0, "rotation", yaw_quaternions(clip.root_yaw))
    grips = _sample_columns(traj.times, traj.claw_grip, clip.source_times) > 0.5
    claw_of = {c.node: k for k, c in enumerate(spec.claws)}
    for i, node in enumerate(spec.nodes):
        animator.channel(node_indices[i], "translation", clip.body[:, i])
        claw = claw_of.get(i)
        if claw is not None:
            scale = np.where(grips[:, claw], CLAW_SCALE[1], CLAW_SCALE[0]) * node.radius
            animator.channel(node_indices[i], "scale", np.repeat(scale[:, None], 3, axis=1), interpolation="STEP")
    rest = spec.rest_positions
    counters = {"bone": 0, "muscle": 0}
    for kind, a, b, radius, _label in _segments(spec):
        index = segment_indices[kind][counters[kind]]
        counters[kind] += 1
        t, r, s = segment_transforms(clip.body[:, a], clip.body[:, b], rest[b] - rest[a], radius)
        animator.channel(index, "translation", t)
        animator.channel(index, "rotation", r)
        animator.channel(index, "scale", s)


def _extras(traj: Trajectory, spec: CreatureSpec, clip: ClipSamples, mode: str, fps: float, loop: LoopWindow | None,
            node_indices: list[int], segment_indices: dict[str, list[int]]) -> dict:
    from crawlies.creatures.format import spec_to_dict

    commands = _sample_columns(traj.times, traj.muscle_command, clip.source_times)
    grips = _sample_columns(traj.times, traj.claw_grip, clip.source_times) > 0.5
    return {
        "format_version": CLIP_FORMAT_VERSION,
        "creature": spec_to_dict(spec),
        "root_node": 0,
        "nodes": node_indices,
        "bones": segment_indices["bone"],
        "muscles": segment_indices["muscle"],
        "root_motion": mode,
        "fps": float(fps),
        "source_start_time": float(clip.source_times[0]),
        "loop": loop.to_dict() if loop is not None else None,
        "muscle_command": np.round(commands, 4).tolist(),
        "claw_grip": grips.astype(int).tolist(),
        "metadata": traj.metadata,
    }


def _sample_columns(times, values, at) -> NDArray[np.float64]:
    """Each column of ``values`` (F, C) linearly interpolated at times ``at`` (K,): shape (K, C)."""
    values = np.asarray(values, dtype=np.float64).reshape(len(times), -1)
    out = np.zeros((len(at), values.shape[1]))
    for k in range(values.shape[1]):
        out[:, k] = np.interp(at, times, values[:, k])
    return out


def _version() -> str:
    """The installed crawlies' version (``"unknown"`` for a copy that is not installed): read from the package
    metadata, since render/ may not import the ``crawlies`` facade above it."""
    from importlib import metadata

    try:
        return metadata.version("crawlies")
    except metadata.PackageNotFoundError:
        return "unknown"


def export_gltf(traj: Trajectory, path: str | Path, *, fps: float = 30.0, loop: LoopWindow | None = None,
                root_motion: str | None = None) -> ExportSummary:
    """Write ``traj`` as a ``.glb`` (binary) or ``.gltf`` (JSON with the buffer embedded as a data URI).

    See :func:`build_gltf` for the arguments. Raises ``ValueError`` for another suffix, a failed or
    malformed trajectory, or a trajectory without its creature.
    """
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ValueError(f"export: {path}: expected a {' or '.join(SUFFIXES)} file name")
    gltf = build_gltf(traj, fps=fps, loop=loop, root_motion=root_motion)
    times = _read_accessor(gltf, gltf.animations[0].samplers[0].input)
    duration = float(times[-1])
    write_gltf(gltf, path)
    return ExportSummary(path=path, key_count=len(times), duration=duration,
                         fps=(len(times) - 1) / duration if duration > 0 else math.inf,
                         node_count=len(gltf.nodes), root_motion=gltf.extras["crawlies"]["root_motion"], loop=loop)


def write_gltf(gltf: pygltflib.GLTF2, path: str | Path) -> Path:
    """Write a built document as ``.glb`` (binary) or ``.gltf`` (JSON, buffer as a data URI), through a temp file."""
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ValueError(f"export: {path}: expected a {' or '.join(SUFFIXES)} file name")
    if path.suffix.lower() == ".glb":
        data = b"".join(gltf.save_to_bytes() or ())
    else:
        gltf.convert_buffers(pygltflib.BufferFormat.DATAURI)
        data = gltf.gltf_to_json().encode("utf-8")
    if not data:
        raise ValueError(f"export: {path}: the glTF document serialised to nothing")
    with atomic_output(path) as tmp:  # a full disk or a kill leaves the old file (or none), never a 0-byte one
        tmp.write_bytes(data)
    return path


# -- reading a clip back -----------------------------------------------------------------------------
_WIDTHS = {pygltflib.SCALAR: 1, pygltflib.VEC2: 2, pygltflib.VEC3: 3, pygltflib.VEC4: 4}
_DTYPES = {pygltflib.FLOAT: np.float32, pygltflib.UNSIGNED_INT: np.uint32, pygltflib.UNSIGNED_SHORT: np.uint16}


def _read_accessor(gltf: pygltflib.GLTF2, index: int) -> NDArray:
    """The values of accessor ``index`` (tightly packed bufferViews only), shape (count,) or (count, width)."""
    accessor = gltf.accessors[index]
    view = gltf.bufferViews[accessor.bufferView]
    width, dtype = _WIDTHS[accessor.type], np.dtype(_DTYPES[accessor.componentType])
    if view.byteStride not in (None, width * dtype.itemsize):
        raise ValueError(f"accessor {index}: interleaved bufferViews are not supported")
    blob = gltf.binary_blob()
    offset = (view.byteOffset or 0) + (accessor.byteOffset or 0)
    values = np.frombuffer(blob, dtype=dtype, count=accessor.count * width, offset=offset)
    return values.reshape(accessor.count, width) if width > 1 else values


def _channels(gltf: pygltflib.GLTF2) -> tuple[NDArray[np.float64], dict[tuple[int, str], NDArray[np.float64]]]:
    """Key times [s] (K,) and every channel's keys by (node, path), from the first animation."""
    animation = gltf.animations[0]
    times = None
    out = {}
    for channel in animation.channels:
        sampler = animation.samplers[channel.sampler]
        keys = _read_accessor(gltf, sampler.input).astype(np.float64)
        if times is None:
            times = keys
        elif keys.shape != times.shape or not np.array_equal(keys, times):
            raise ValueError("clip: expected every channel keyed at the same times")
        out[(channel.target.node, channel.target.path)] = _read_accessor(gltf, sampler.output).astype(np.float64)
    if times is None:
        raise ValueError("clip: the animation has no channels")
    return times, out


def load_gltf(path: str | Path) -> pygltflib.GLTF2:
    """Load a ``.glb``/``.gltf`` with its buffer as a binary blob; ``ValueError`` naming the file if unreadable."""
    from crawlies.creatures.textfile import read_data_bytes

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    data = read_data_bytes(path, limit=LIMITS.array_bytes, limit_name="limits.array_bytes")
    try:
        if path.suffix.lower() == ".glb":
            gltf = pygltflib.GLTF2.load_from_bytes(data)
        else:
            gltf = pygltflib.GLTF2.gltf_from_json(data.decode("utf-8"))
    except Exception as exc:  # pygltflib raises assorted errors for broken files
        raise ValueError(f"{path}: not a readable glTF file: {exc}") from exc
    if gltf is None:
        raise ValueError(f"{path}: not a readable glTF file")
    gltf.convert_buffers(pygltflib.BufferFormat.BINARYBLOB)
    return gltf


def clip_node_positions(gltf: pygltflib.GLTF2) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Key times [s] (K,) and world positions [m] (K, N, 3) of a crawlies clip's point masses."""
    info = _crawlies_extras(gltf)
    times, channels = _channels(gltf)
    count = len(times)
    root = gltf.nodes[info["root_node"]]
    root_t = channels.get((info["root_node"], "translation"), np.tile(root.translation or [0.0] * 3, (count, 1)))
    root_q = channels.get((info["root_node"], "rotation"), np.tile(root.rotation or [0.0, 0.0, 0.0, 1.0], (count, 1)))
    local = np.stack([channels.get((k, "translation"), np.tile(gltf.nodes[k].translation or [0.0] * 3, (count, 1)))
                      for k in info["nodes"]], axis=1)
    world = root_t[:, None, :] + quaternion_rotate(root_q[:, None, :], local)
    return times, world


def _crawlies_extras(gltf: pygltflib.GLTF2) -> dict:
    info = (gltf.extras or {}).get("crawlies")
    if not isinstance(info, dict):
        raise ValueError("clip: not a crawlies clip (no extras.crawlies; export it with `crawlies export`)")
    if info.get("format_version") != CLIP_FORMAT_VERSION:
        raise ValueError(f"clip: extras.crawlies.format_version: expected {CLIP_FORMAT_VERSION}, "
                         f"got {info.get('format_version')!r}")
    return info


def trajectory_from_gltf(path: str | Path) -> Trajectory:
    """Rebuild a :class:`Trajectory` from a clip written by :func:`export_gltf` (for ``crawlies render``).

    Positions come from the node transforms (root ∘ point-mass translation) at the key times; the
    creature, muscle commands and claw grips from the extras. Times start at 0; ``metadata["clip"]``
    holds the root-motion mode, the key rate, the loop window (if any) and the source file.
    """
    from crawlies.creatures.format import spec_from_dict

    gltf = load_gltf(path)
    try:
        info = _crawlies_extras(gltf)
        spec = spec_from_dict(info["creature"], source=f"{path}: extras.crawlies.creature")
        times, positions = clip_node_positions(gltf)
    except (KeyError, IndexError, TypeError) as exc:
        raise ValueError(f"{path}: malformed crawlies clip: {exc!r}") from exc
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    count = len(times)
    lengths = np.stack([np.linalg.norm(positions[:, m.a] - positions[:, m.b], axis=-1) / m.rest_length
                        for m in spec.muscles], axis=1) if spec.muscles else np.zeros((count, 0))
    commands = np.asarray(info.get("muscle_command") or np.zeros((count, len(spec.muscles))), dtype=np.float64)
    grips = np.asarray(info.get("claw_grip") or np.zeros((count, len(spec.claws))), dtype=np.float64)
    metadata = dict(info.get("metadata") or {})
    metadata["clip"] = {"path": str(path), "root_motion": info.get("root_motion"), "fps": info.get("fps"),
                        "loop": info.get("loop"), "source_start_time": info.get("source_start_time")}
    return Trajectory(
        times=times,
        positions=positions,
        muscle_length=lengths,
        muscle_command=commands.reshape(count, len(spec.muscles)),
        claw_grip=grips.reshape(count, len(spec.claws)),
        creature=spec,
        metadata=metadata,
    )
