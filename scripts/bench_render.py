"""Renderer throughput: frames per second at 640×480, shadows on and off, on whatever OpenGL is here.

    python scripts/bench_render.py                    # quadruped-3d, writes benchmarks/render.md
    python scripts/bench_render.py --smoke            # seconds-long sanity run (used by the tests)
    python scripts/bench_render.py --approaches       # also time the ways of updating parts per frame
    python scripts/bench_render.py --out FILE.md

Two rates are reported: ``render`` is FrameRenderer.render alone (scene update, shadow and forward
passes, read-back, labels and caption), best of several runs; ``mp4`` is render_trajectory end to
end (context creation, camera path, H.264 encoding in ffmpeg) for a 10 s clip, frames / wall time.

CPU time per frame (all threads, ffmpeg's too for the MP4) is reported beside each rate: unlike the
rate, it barely changes when other processes share the cores, so it compares runs on a busy machine
(on an idle 2-core machine, frames/s lies between 1000 and 2000 / CPU ms, as llvmpipe overlaps the
Python thread with its rasteriser threads).

``--approaches`` times four ways to move a creature's parts every frame (all with crawlies' shaders):
one merged mesh whose vertex buffer is refilled in place (what crawlies uses); one instanced mesh
per part type whose instance buffer is refilled in place; the same instanced meshes rebuilt every
frame; and one scene node per part, moved with ``Scene.set_pose``; plus the merged mesh drawn with
pyrender's own shaders.
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_args import cpu_name

import crawlies
from crawlies.creatures.trajectory import Trajectory


def bench_creature(name: str = "quadruped-3d"):
    """The library creature ``name`` if it exists, else a builder-made 3D quadruped (15 nodes, 44 springs)."""
    try:
        return crawlies.load_creature(name)
    except (AttributeError, ValueError, KeyError, FileNotFoundError):
        pass
    b = crawlies.CreatureBuilder(dims=3, name="bench-quadruped-3d")
    body = [b.node((x, 0.4, z)) for x in (-0.3, 0.0, 0.3) for z in (-0.15, 0.15)]
    for i in range(len(body)):
        for j in range(i + 1, len(body)):
            b.bone(body[i], body[j])
    head = b.node((0.45, 0.5, 0.0), mass=0.5)
    b.bone(head, body[4])
    b.bone(head, body[5])
    b.muscle(head, body[2])
    for k, hip in enumerate((0, 1, 4, 5)):
        x, _, z = (-0.3 if k < 2 else 0.3), 0.0, (-0.15 if k % 2 == 0 else 0.15)
        knee = b.node((x, 0.2, 1.4 * z), mass=0.3)
        foot = b.node((x, 0.05, 1.6 * z), mass=0.2)
        b.bone(body[hip], knee)
        b.bone(knee, foot)
        b.muscle(knee, body[hip ^ 1])
        b.muscle(knee, body[2 if k < 2 else 3])
        b.muscle(foot, body[hip ^ 1])
        b.muscle(foot, body[2 if k < 2 else 3])
        b.claw(foot, 20.0)
    return b.build()


def gait_trajectory(spec, seconds: float, rate: float = 200.0) -> Trajectory:
    """A synthetic walk: the body advances along +x at 0.4 m/s, low nodes step, muscles and claws cycle."""
    t = np.arange(int(seconds * rate) + 1) / rate
    rest = spec.rest_positions
    phase = np.arange(spec.node_count) * 1.3
    lift = np.clip(np.sin(2 * np.pi * 1.5 * t[:, None] + phase[None, :]), 0.0, None)
    low = (rest[:, 1] < np.median(rest[:, 1]))[None, :]
    pos = np.repeat(rest[None], len(t), axis=0)
    pos[:, :, 0] += 0.4 * t[:, None] + 0.03 * np.sin(2 * np.pi * 1.5 * t[:, None] + phase[None, :])
    pos[:, :, 1] += 0.05 * lift * low
    m, c = len(spec.muscles), len(spec.claws)
    command = np.sin(2 * np.pi * 1.5 * t[:, None] + np.arange(m)[None, :])
    grip = (np.sin(2 * np.pi * 1.5 * t[:, None] + np.pi * np.arange(c)[None, :]) > 0).astype(float)
    return Trajectory(t, pos, 1.0 + 0.2 * command, command, grip, creature=spec,
                      metadata={"task": "walk", "fitness": 4.0})


def _cpu_seconds() -> float:
    """CPU time of this process (all threads, llvmpipe's included) and its finished children [s]."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def render_fps(spec, traj, size, shadows: bool, frames: int, repeats: int) -> tuple[float, float]:
    """Best frames/s of FrameRenderer.render over ``frames`` consecutive video frames, and the lowest CPU ms/frame."""
    from crawlies.render import FrameRenderer
    from crawlies.render.sampling import plan_frames

    with FrameRenderer(spec, size=size, shadows=shadows) as renderer:
        plan = plan_frames(traj, spec, fps=30.0, camera=renderer.camera)
        frames = min(frames, plan.frame_count)
        renderer.render(plan.positions[0], plan.muscle_command[0], plan.claw_grip[0])  # compile shaders
        best, cpu_ms = 0.0, float("inf")
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), _cpu_seconds()
            for k in range(frames):
                renderer.render(plan.positions[k], plan.muscle_command[k], plan.claw_grip[k],
                                target=plan.targets[k], caption=f"{spec.name}\nt = {plan.times[k]:.2f} s")
            best = max(best, frames / (time.perf_counter() - t0))
            cpu_ms = min(cpu_ms, 1e3 * (_cpu_seconds() - c0) / frames)
        return best, cpu_ms


def mp4_fps(traj, size, shadows: bool, seconds: float) -> tuple[float, float, int]:
    """Frames/s, CPU ms per frame (ffmpeg's included) and frame count of render_trajectory writing an MP4."""
    from crawlies.render import render_trajectory

    done = []
    with tempfile.TemporaryDirectory() as tmp:
        t0, c0 = time.perf_counter(), _cpu_seconds()
        render_trajectory(traj, Path(tmp) / "bench.mp4", size=size, shadows=shadows, seconds=seconds, caption=True,
                          progress=lambda k, n: done.append(k))
        wall, cpu = time.perf_counter() - t0, _cpu_seconds() - c0
    return len(done) / wall, 1e3 * cpu / len(done), len(done)


def _gl_device(spec) -> str:
    from crawlies.render import FrameRenderer

    with FrameRenderer(spec, size=(64, 64)) as renderer:
        return renderer.gl_device




# -- part-update strategies (--approaches) ---------------------------------------------------------------
def _segment_poses(geometry, a, b, radii):
    frames, length = geometry.segment_frames(a, b)
    poses = np.zeros((len(a), 4, 4))
    poses[:, :3, :3] = frames * np.stack([radii, radii, length], axis=1)[:, None, :]
    poses[:, :3, 3], poses[:, 3, 3] = a, 1.0
    return poses


def _sphere_poses(centres, radii):
    poses = np.zeros((len(centres), 4, 4))
    poses[:, [0, 1, 2], [0, 1, 2]] = radii[:, None]
    poses[:, :3, 3], poses[:, 3, 3] = centres, 1.0
    return poses


class _Parts:
    """Instance transforms and colour buckets of every part, as the instanced strategies need them."""

    LEVELS = 9

    def __init__(self, scene) -> None:
        from crawlies.render import geometry
        from crawlies.render import scene as scene_module

        self.g, self.sm, self.s = geometry, scene_module, scene
        self.colours = {"node": self.sm.PALETTE.node, "bone": self.sm.PALETTE.bone,
                        "claw_open": self.sm.PALETTE.claw_open, "claw_grip": self.sm.PALETTE.claw_grip}
        u = np.linspace(-1, 1, self.LEVELS)
        for k, rgb in enumerate(self.sm.muscle_colours(u)):
            self.colours[f"muscle{k}"] = tuple(rgb)
        tubes = {"bone", *(f"muscle{k}" for k in range(self.LEVELS))}
        self.kinds = {name: "tube" if name in tubes else "sphere" for name in self.colours}

    def poses(self, p, command, grip) -> dict[str, np.ndarray]:
        s, r = self.s, self.s._radii
        out = {"node": _sphere_poses(p[s._body_nodes], r[s._body_nodes])}
        closed = np.asarray(grip) > 0.5 if grip is not None else np.zeros(len(s._claw_nodes), bool)
        for name, mask, scale in (("claw_open", ~closed, 1.2), ("claw_grip", closed, 1.6)):
            idx = s._claw_nodes[mask]
            out[name] = _sphere_poses(p[idx], scale * r[idx])
        e = s._bone_ends
        out["bone"] = _segment_poses(self.g, p[e[:, 0]], p[e[:, 1]], s._bone_radii)
        e = s._muscle_ends
        all_muscles = _segment_poses(self.g, p[e[:, 0]], p[e[:, 1]], s._muscle_radii)
        u = np.zeros(len(e)) if command is None else np.asarray(command)
        level = np.rint((np.clip(u, -1, 1) + 1) / 2 * (self.LEVELS - 1)).astype(int)
        for k in range(self.LEVELS):
            out[f"muscle{k}"] = all_muscles[level == k]
        return out

    def template(self, name):
        return self.s._tube if self.kinds[name] == "tube" else self.s._sphere

    def material(self, pyrender, name):
        rgb = self.sm.srgb_to_linear(self.colours[name])
        return pyrender.MetallicRoughnessMaterial(baseColorFactor=(*rgb, 1.0), metallicFactor=0.0, roughnessFactor=0.5)


def _instanced_strategy(rebuild: bool):
    def install(renderer, backend):
        from OpenGL import GL

        pr = backend.pyrender

        class PosePrimitive(pr.Primitive):
            dirty = False

            def _bind(self):
                super()._bind()
                if self.dirty:
                    data = np.ascontiguousarray(np.transpose(self.poses, (0, 2, 1)), dtype=np.float32)
                    GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self._buffers[1])
                    GL.glBufferData(GL.GL_ARRAY_BUFFER, data.nbytes, data, GL.GL_DYNAMIC_DRAW)
                    self.dirty = False

        parts = _Parts(renderer._scene)
        materials = {name: parts.material(pr, name) for name in parts.colours}

        def new_mesh(name, poses):
            t = parts.template(name)
            prim = PosePrimitive(positions=t.positions, normals=t.normals, indices=t.indices, material=materials[name],
                                 poses=poses if len(poses) else np.eye(4)[None])
            return pr.Mesh(primitives=[prim])

        nodes = {name: renderer._scene.scene.add(new_mesh(name, np.eye(4)[None])) for name in parts.colours}

        def update(p, command=None, grip=None):
            for name, poses in parts.poses(p, command, grip).items():
                node = nodes[name]
                if rebuild:
                    node.mesh = new_mesh(name, poses)
                elif len(poses):
                    node.mesh.primitives[0].poses = poses
                    node.mesh.primitives[0].dirty = True
                node.mesh.is_visible = len(poses) > 0

        return update

    return install


def _node_per_part(renderer, backend):
    pr = backend.pyrender
    parts = _Parts(renderer._scene)
    meshes = {}
    for name in parts.colours:
        t = parts.template(name)
        prim = pr.Primitive(positions=t.positions, normals=t.normals, indices=t.indices,
                            material=parts.material(pr, name))
        meshes[name] = pr.Mesh(primitives=[prim])
    scene = renderer._scene.scene
    pool = {kind: [] for kind in ("sphere", "tube")}

    def update(p, command=None, grip=None):
        used = {"sphere": 0, "tube": 0}
        for name, poses in parts.poses(p, command, grip).items():
            kind = parts.kinds[name]
            for pose in poses:
                if used[kind] == len(pool[kind]):
                    pool[kind].append(scene.add(meshes[name]))
                node = pool[kind][used[kind]]
                node.mesh = meshes[name]
                node.mesh.is_visible = True
                scene.set_pose(node, pose)
                used[kind] += 1

    return update


def _merged(renderer, backend):
    return None


def _merged_stock_shaders(renderer, backend):
    from pyrender.shader_program import ShaderProgramCache

    renderer._offscreen._renderer._program_cache = ShaderProgramCache()
    return None


APPROACHES = [
    ("one merged mesh, vertex buffer refilled in place (crawlies)", _merged),
    ("the same with pyrender's stock PBR shaders", _merged_stock_shaders),
    ("instanced mesh per part type (13), instance buffer refilled in place", _instanced_strategy(False)),
    ("instanced mesh per part type (13), rebuilt every frame", _instanced_strategy(True)),
    ("one scene node per part", _node_per_part),
]


def time_approach(install, spec, traj, size, shadows: bool, frames: int, repeats: int) -> tuple[float, float]:
    """Best frames/s of rendering ``traj`` with the part-update strategy ``install``, and the lowest CPU ms/frame."""
    from crawlies.render import FrameRenderer
    from crawlies.render.context import load_backend
    from crawlies.render.sampling import plan_frames

    with FrameRenderer(spec, size=size, shadows=shadows) as renderer:
        update = install(renderer, load_backend())
        if update is not None:
            renderer._scene.creature_mesh_node.mesh.is_visible = False
            renderer._scene.update = update
        plan = plan_frames(traj, spec, fps=30.0, camera=renderer.camera)
        frames = min(frames, plan.frame_count)
        renderer.render(plan.positions[0], plan.muscle_command[0], plan.claw_grip[0])
        best, cpu_ms = 0.0, float("inf")
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), _cpu_seconds()
            for k in range(frames):
                renderer.render(plan.positions[k], plan.muscle_command[k], plan.claw_grip[k], target=plan.targets[k],
                                distance_labels=False)
            best = max(best, frames / (time.perf_counter() - t0))
            cpu_ms = min(cpu_ms, 1e3 * (_cpu_seconds() - c0) / frames)
        return best, cpu_ms


def approaches_table(spec, traj, size, frames: int, repeats: int) -> list[tuple[str, float, float, float, float]]:
    """(strategy, frames/s and CPU ms/frame with shadows, the same without) for each part-update strategy."""
    return [(name, *time_approach(install, spec, traj, size, True, frames, repeats),
             *time_approach(install, spec, traj, size, False, frames, repeats)) for name, install in APPROACHES]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny sizes and few frames; writes nothing")
    parser.add_argument("--creature", default="quadruped-3d")
    parser.add_argument("--size", default="640x480", help="WIDTHxHEIGHT")
    parser.add_argument("--frames", type=int, default=90, help="frames per render timing run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--approaches", action="store_true", help="also compare part-update strategies")
    parser.add_argument("--out", default="benchmarks/render.md", help="markdown report (not written with --smoke)")
    args = parser.parse_args(argv)

    size = (96, 72) if args.smoke else tuple(int(v) for v in args.size.lower().split("x"))
    frames, repeats, clip = (5, 1, 0.2) if args.smoke else (args.frames, args.repeats, 10.0)
    spec = bench_creature(args.creature)
    traj = gait_trajectory(spec, clip if args.smoke else max(clip, frames / 30.0))
    load_before = os.getloadavg()[0]
    rows = []
    for shadows in (True, False):
        rate, cpu = render_fps(spec, traj, size, shadows, frames, repeats)
        rows.append((shadows, rate, cpu, *mp4_fps(traj, size, shadows, clip)))
    approaches = approaches_table(spec, traj, size, frames, repeats) if args.approaches else []

    device = f"{cpu_name()} × {os.cpu_count()} cores; OpenGL: {_gl_device(spec)}"
    lines = [
        f"creature: {spec.name} ({spec.node_count} nodes, {spec.spring_count} springs, {len(spec.claws)} claws)",
        f"size: {size[0]}x{size[1]}; device: {device}",
        "",
        "| shadows | render [frames/s] | render CPU [ms/frame] | mp4 end to end [frames/s] | mp4 CPU [ms/frame]"
        " | mp4 frames |",
        "|---|---|---|---|---|---|",
        *[f"| {'on' if s else 'off'} | {r:.1f} | {c:.0f} | {v:.1f} | {vc:.0f} | {n} |" for s, r, c, v, vc, n in rows],
    ]
    if approaches:
        lines += ["", "| part update strategy | shadows on [frames/s] | on: CPU [ms/frame] | shadows off [frames/s]"
                  " | off: CPU [ms/frame] |", "|---|---|---|---|---|",
                  *[f"| {name} | {on:.1f} | {con:.0f} | {off:.1f} | {coff:.0f} |"
                    for name, on, con, off, coff in approaches]]
    print("\n".join(lines))
    if not args.smoke and args.out:
        command = "python scripts/bench_render.py " + " ".join(argv if argv is not None else sys.argv[1:])
        block = [
            f"- date: {datetime.datetime.now().isoformat(timespec='minutes')}",
            f"- command: `{command.strip()}`",
            f"- load average before the run: {load_before:.2f} (other processes share these cores)",
            "",
            *lines,
        ]
        write_report(Path(args.out), block)
    return 0


BEGIN, END = "<!-- bench_render: begin -->", "<!-- bench_render: end -->"


def write_report(path: Path, block: list[str]) -> None:
    """Replace the measured block between the markers in ``path``, keeping the notes around it."""
    text = path.read_text() if path.exists() else f"# Renderer throughput\n\n{BEGIN}\n{END}\n"
    if BEGIN not in text or END not in text:
        text = text.rstrip("\n") + f"\n\n{BEGIN}\n{END}\n"
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(head + BEGIN + "\n" + "\n".join(block) + "\n" + END + tail)


if __name__ == "__main__":
    sys.exit(main())
