"""``crawlies export INPUT --out clip.glb [--loop]``: a glTF 2.0 animation for game engines and DCC tools."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="export a gait as a glTF 2.0 animation (.glb/.gltf), optionally one seamless loop",
        description="Write a creature's motion as a glTF 2.0 file: one node per point mass, bone and muscle, "
        "animated by translation/rotation/scale channels. INPUT is a trajectory (.npz), a run directory or its "
        "best.json (re-simulated), or a clip exported earlier (.glb/.gltf). See docs/export.md.",
    )
    p.add_argument("input", help="traj.npz, RUN_DIR, best.json, or an exported .glb/.gltf")
    p.add_argument("--out", required=True, help="output file: .glb (binary) or .gltf (JSON, buffer embedded)")
    p.add_argument("--fps", type=float, default=30.0, help="key rate of the animation [1/s] (default 30)")
    p.add_argument("--loop", action="store_true",
                   help="export only the most periodic gait cycle, closed so that it loops seamlessly")
    p.add_argument("--root-motion", choices=("keep", "separate", "strip"), default=None,
                   help="keep: world motion on every part; separate: travel and turning on the root node; "
                   "strip: in place (default: separate with --loop, else keep)")
    p.add_argument("--min-period", type=float, default=0.25, help="--loop: shortest period searched [s] (default 0.25)")
    p.add_argument("--max-period", type=float, default=None,
                   help="--loop: longest period searched [s] (default: half the trajectory)")
    p.add_argument("--force", action="store_true", help="--loop: export the best window even if it is not periodic")
    p.add_argument("--device", default=None, help="cpu or cuda, for re-simulating a run (default: cuda when present)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from crawlies.cli import UserError
    from crawlies.render.gltf_export import SUFFIXES, export_gltf
    from crawlies.render.loop import find_loop

    out = Path(args.out)
    if out.suffix.lower() not in SUFFIXES:
        raise UserError(f"--out: expected a .glb or .gltf file name, got {args.out!r}")
    if not args.fps > 0:
        raise UserError(f"--fps: expected a positive rate, got {args.fps}")
    if (args.force or args.max_period is not None) and not args.loop:
        raise UserError("--force and --max-period apply to --loop only")
    traj = load_trajectory(args.input, device=args.device)
    window = None
    if args.loop:
        window = find_loop(traj, min_period=args.min_period, max_period=args.max_period)
        print(window.summary())
        if not window.periodic and not args.force:
            raise UserError(f"{args.input}: no periodic window to loop ({window.reason}); "
                            "--force exports the best window anyway")
    summary = export_gltf(traj, out, fps=args.fps, loop=window, root_motion=args.root_motion)
    name = traj.creature.name if traj.creature is not None else "creature"
    print(f"{name}: {summary.node_count} nodes, {summary.key_count} keys over {summary.duration:.3f} s "
          f"({summary.fps:.2f} keys/s), root motion {summary.root_motion} -> {summary.path}")
    return 0


def load_trajectory(path: str, *, device: str | None = None):
    """The trajectory behind an export input: a ``.npz``, an exported clip, or a run (re-simulated)."""
    from crawlies.cli import UserError
    from crawlies.creatures.trajectory import Trajectory

    source = Path(path)
    if not source.exists():
        raise FileNotFoundError(f"{path}: no such file or directory")
    suffix = source.suffix.lower()
    if suffix == ".npz":
        return Trajectory.load(source)
    if suffix in (".glb", ".gltf"):
        from crawlies.render.gltf_export import trajectory_from_gltf

        return trajectory_from_gltf(source)
    if source.is_dir():
        source = source / "best.json"
        if not source.is_file():
            raise UserError(f"{path}: a run directory must contain best.json")
    elif suffix != ".json":
        raise UserError(f"{path}: expected a .npz trajectory, a .glb/.gltf clip, a run directory or best.json")
    return _replay(source, device)


def _replay(best: Path, device: str | None):
    """Re-simulate a run's best.json (``crawlies.replay``), recording 100 frames per second."""
    from crawlies import replay

    result = replay(best, device=device, record=True, fps=100.0)
    return result.trajectory
