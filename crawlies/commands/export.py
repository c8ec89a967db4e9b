"""``crawlies export INPUT --out clip.glb [--loop]``: a glTF 2.0 animation for game engines and DCC tools."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from crawlies.commands.checks import add_overwrite_flag

log = logging.getLogger(__name__)

#: ``--loop`` on a run re-simulates this many times the evaluated duration (unless ``--seconds``): a 10 s
#: evaluation holds two cycles of at most 5 s, but gaits settle late and op-code loops run up to ~9 s.
LOOP_REPLAY_FACTOR = 3.0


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
    p.add_argument("--controller-period", type=float, default=None,
                   help="--loop: the controller's period [s], so that seams k periods apart are tried (default: "
                   "the run's controller's, when INPUT is a run; 0: do not use one)")
    p.add_argument("--settle", type=float, default=0.0,
                   help="--loop: skip the first SETTLE seconds (the transient from rest) (default 0)")
    p.add_argument("--seconds", type=float, default=None,
                   help="a run INPUT: re-simulate this many seconds instead of the evaluated duration "
                   f"(default with --loop: {LOOP_REPLAY_FACTOR:g} times it); the same controller runs on, and the "
                   "clip is the simulated motion")
    p.add_argument("--device", default=None, help="cpu or cuda, for re-simulating a run (default: cuda when present)")
    add_overwrite_flag(p)
    p.set_defaults(func=_run)


def _run(args) -> int:
    from crawlies.cli import UserError
    from crawlies.commands.checks import check_flag_limits, check_output
    from crawlies.creatures.loop import find_loop
    from crawlies.render.gltf_export import SUFFIXES, export_gltf

    out = Path(args.out)
    if out.suffix.lower() not in SUFFIXES:
        raise UserError(f"--out: expected a .glb or .gltf file name, got {args.out!r}")
    check_output(out, overwrite=args.overwrite)
    check_flag_limits(args, {"fps": "fps", "seconds": "seconds"})
    if not args.fps > 0:
        raise UserError(f"--fps: expected a positive rate, got {args.fps}")
    loop_only = args.force or args.max_period is not None or args.controller_period is not None or args.settle
    if loop_only and not args.loop:
        raise UserError("--force, --max-period, --controller-period and --settle apply to --loop only")
    if args.seconds is not None and not args.seconds > 0:
        raise UserError(f"--seconds: expected a positive duration, got {args.seconds}")
    if args.controller_period is not None and args.controller_period < 0:
        raise UserError(f"--controller-period: expected a period >= 0 [s], got {args.controller_period}")
    traj, period = load_gait(args.input, device=args.device, seconds=args.seconds, loop=args.loop)
    if args.controller_period is not None:
        period = args.controller_period or None
    window = None
    if args.loop:
        window = find_loop(traj, min_period=args.min_period, max_period=args.max_period, controller_period=period,
                           settle=args.settle)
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
    return load_gait(path, device=device)[0]


def load_gait(path: str, *, device: str | None = None, seconds: float | None = None, loop: bool = False):
    """The trajectory behind an export input and its controller's period [s] (None when unknown).

    A run (directory or best.json) is re-simulated for ``seconds``; by default for its evaluated
    duration, or :data:`LOOP_REPLAY_FACTOR` times that when the trajectory is for a ``loop`` search.
    """
    from crawlies.cli import UserError
    from crawlies.creatures.trajectory import Trajectory

    source = Path(path)
    if not source.exists():
        raise FileNotFoundError(f"{path}: no such file or directory")
    suffix = source.suffix.lower()
    if source.is_dir():
        source = source / "best.json"
        if not source.is_file():
            raise UserError(f"{path}: a run directory must contain best.json")
    elif suffix not in (".json", ".npz", ".glb", ".gltf"):
        raise UserError(f"{path}: expected a .npz trajectory, a .glb/.gltf clip, a run directory or best.json")
    if source.suffix.lower() == ".json":
        return _replay(source, device, seconds, LOOP_REPLAY_FACTOR if loop else 1.0)
    if seconds is not None:
        raise UserError("--seconds applies to a run (directory or best.json), which is re-simulated")
    if suffix == ".npz":
        return Trajectory.load(source), None
    from crawlies.render.gltf_export import trajectory_from_gltf

    return trajectory_from_gltf(source), None


def _replay(best: Path, device: str | None, seconds: float | None, factor: float):
    """Re-simulate a run's best.json (``crawlies.replay``), recording 100 frames per second; for
    ``seconds`` (default ``factor`` × the evaluated duration) the same controller runs on (or stops
    early) in one simulation from rest, whose first seconds are the evaluated motion."""
    from dataclasses import replace

    from crawlies import replay
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.simulate import simulate
    from crawlies.kernels.tasks import Task, controller_period
    from crawlies.runs import read_best_file

    result = replay(best, device=device, record=True, fps=100.0)
    traj = result.recorded()
    doc = read_best_file(best)
    defaulted = seconds is None and factor != 1.0
    if defaulted:
        seconds = factor * float(doc["seconds"])
    if seconds is not None:
        options = Task.from_dict(doc["task"]).sim_options(result.creature, SimOptions.from_dict(doc["sim"]))
        record_every = max(1, round(1.0 / (100.0 * options.dt)))
        longer = simulate(result.creature, controls=[result.program], seconds=seconds, options=options,
                          device=result.device, record_every=record_every)[0]
        if longer.failed and defaulted:  # it ran past the evaluated duration into trouble: keep what was evaluated
            log.warning("%s: the %g s re-simulation failed at step %d; using the evaluated %g s", best, seconds,
                        longer.failed_step, float(doc["seconds"]))
        else:
            traj = replace(longer, metadata={**traj.metadata, "seconds": float(seconds)})
    return traj, controller_period(result.program)
