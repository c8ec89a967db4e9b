"""``crawlies render RUN_DIR | best.json | traj.npz | clip.glb --out FILE``: an offscreen replay video."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from crawlies.commands.checks import add_overwrite_flag


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render",
        help="render a run, genome, trajectory or exported clip to MP4/GIF/PNG",
        description="Render headlessly (EGL) a run directory, a best.json (re-simulated), a trajectory "
        "(.npz) or an exported glTF clip (.glb/.gltf). The output type follows --out's suffix: .mp4 "
        "(H.264), .gif, or .png (a contact sheet of frames).",
    )
    p.add_argument("source", help="run directory, best.json, traj.npz, or clip.glb/.gltf")
    p.add_argument("--out", required=True, help="output file: .mp4, .gif or .png")
    add_render_options(p)
    add_overwrite_flag(p)
    p.set_defaults(func=_run)


def add_render_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fps", type=float, default=30.0, help="video frames per second (default 30)")
    p.add_argument("--size", default="640x480", help="WIDTHxHEIGHT in pixels (default 640x480)")
    p.add_argument("--camera", choices=("follow", "fixed"), default="follow",
                   help="follow the creature or stay put (default follow)")
    p.add_argument("--azimuth", type=float, default=None, help="camera azimuth [deg] (2D default 0, 3D 35)")
    p.add_argument("--elevation", type=float, default=None, help="camera elevation [deg]")
    p.add_argument("--distance", type=float, default=None, help="camera distance [m]")
    p.add_argument("--seconds", type=float, default=None, help="render only the first S seconds")
    p.add_argument("--no-shadows", action="store_true", help="faster, flatter frames")
    p.add_argument("--no-caption", action="store_true", help="omit the caption")


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480), each side in [16, ``LIMITS.image_side``] pixels."""
    from crawlies.cli import UserError
    from crawlies.creatures.limits import LIMITS

    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size: expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    side = LIMITS.image_side
    if not (16 <= w <= side and 16 <= h <= side):
        raise UserError(f"--size: expected each side in [16, {side}] pixels (the limit), got {text!r}")
    return w, h


def camera_from(args):
    from crawlies.render import CameraOptions

    return CameraOptions(azimuth=args.azimuth, elevation=args.elevation, distance=args.distance,
                         follow=args.camera == "follow")


class ProgressBar:
    """A one-line progress bar on stderr (updated in place on a terminal)."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.tty = sys.stderr.isatty()
        self.last = -1

    def __call__(self, done: int, total: int) -> None:
        pct = int(100 * done / max(total, 1))
        if pct == self.last or (not self.tty and pct % 25 and done != total):
            return
        self.last = pct
        bar = "#" * (pct // 4)
        end = "\n" if done >= total else ""
        print(f"\r{self.label} [{bar:<25}] {pct:3d}% ({done}/{total} frames)", end=end, file=sys.stderr,
              flush=True)


def load_trajectory(source: str, *, device: str | None = None):
    """A Trajectory from a run directory, best.json, .npz or exported glTF clip."""
    from crawlies.cli import UserError

    path = Path(source)
    if not path.exists():
        raise UserError(f"{source}: no such file or directory")
    if path.is_dir() or path.suffix == ".json":
        from crawlies.replays import replay

        result = replay(path, device=device, record=True)
        traj = result.recorded()
        traj.metadata.setdefault("fitness", result.fitness)
        return traj
    if path.suffix == ".npz":
        from crawlies.creatures.trajectory import Trajectory

        return Trajectory.load(path)
    if path.suffix in (".glb", ".gltf"):
        from crawlies.render.gltf_export import trajectory_from_gltf

        return trajectory_from_gltf(path)
    raise UserError(f"{source}: expected a run directory, .json, .npz, .glb or .gltf, got {path.suffix!r}")


def caption_for(traj, path_label: str) -> str:
    meta = traj.metadata or {}
    parts = [traj.creature.name if traj.creature else path_label]
    if meta.get("task"):
        parts.append(str(meta["task"]))
    if meta.get("fitness") is not None:
        parts.append(f"fitness {float(meta['fitness']):.3f}")
    return "  ".join(parts)


def _run(args) -> int:
    out = Path(args.out)
    from crawlies.cli import UserError

    if out.suffix not in (".mp4", ".gif", ".png"):
        raise UserError(f"--out: expected a .mp4, .gif or .png file, got {args.out!r}")
    from crawlies.commands.checks import check_flag_limits, check_output

    check_output(out, overwrite=args.overwrite)
    check_flag_limits(args, {"fps": "fps", "seconds": "seconds"})
    if not args.fps > 0:
        raise UserError(f"--fps: expected a positive number, got {args.fps}")
    size = parse_size(args.size)
    traj = load_trajectory(args.source)
    from crawlies.render import contact_sheet, render_trajectory

    camera = camera_from(args)
    if out.suffix == ".png":
        contact_sheet(traj, out, camera=camera, shadows=not args.no_shadows)
    else:
        caption = None if args.no_caption else caption_for(traj, Path(args.source).name)
        render_trajectory(traj, out, fps=args.fps, size=size, camera=camera, seconds=args.seconds, caption=caption,
                          shadows=not args.no_shadows, progress=ProgressBar(f"rendering {out.name}"))
    print(f"wrote {out}")
    return 0
