"""``crawlies simulate CREATURE --seconds S --out traj.npz``."""

from __future__ import annotations

import argparse

from crawlies.commands.checks import add_overwrite_flag


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate a creature (relaxed or randomly actuated) and save its trajectory",
        description="Simulate one creature from its rest pose and write the trajectory (.npz) for "
        "`crawlies render`.",
    )
    p.add_argument("creature", help="built-in name or creature file")
    p.add_argument("--seconds", type=float, default=10.0, help="simulated time [s] (default 10)")
    p.add_argument("--out", default="traj.npz", help="output trajectory file (default traj.npz)")
    p.add_argument("--actuate", choices=("none", "random"), default="none",
                   help="muscle commands: relaxed, or a random periodic controller (default none)")
    p.add_argument("--seed", type=int, default=0, help="seed for --actuate random")
    p.add_argument("--fps", type=float, default=100.0, help="recorded frames per second (default 100)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    add_overwrite_flag(p)
    p.set_defaults(func=_run)


def _run(args) -> int:
    import numpy as np

    from crawlies.cli import UserError
    from crawlies.commands.checks import check_flag_limits, check_output
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.simulate import simulate
    from crawlies.optim.genomes import CpgConfig, CpgProgram

    check_output(args.out, overwrite=args.overwrite)
    check_flag_limits(args, {"seconds": "seconds", "fps": "fps"})
    if not args.seconds > 0:
        raise UserError(f"--seconds: expected a positive duration, got {args.seconds}")
    if not args.fps > 0:
        raise UserError(f"--fps: expected a positive rate, got {args.fps}")
    spec = load_creature(args.creature)
    opts = SimOptions()
    every = max(1, round(1.0 / (args.fps * opts.dt)))
    controls = None
    if args.actuate == "random":
        cfg = CpgConfig()
        x = np.random.default_rng(args.seed).random(cfg.dimension(spec.channel_count))
        controls = [CpgProgram.from_vector(x, spec.channel_count, cfg)]
    traj = simulate(spec, controls=controls, seconds=args.seconds, options=opts, device=args.device,
                    record_every=every)[0]
    com = traj.com
    traj.metadata.update({"command": "simulate", "actuate": args.actuate, "seed": args.seed})
    traj.save(args.out)
    status = f"FAILED at step {traj.failed_step}" if traj.failed else "ok"
    print(f"{spec.name}: {args.seconds:g} s, {traj.frame_count} frames, COM moved "
          f"{com[-1, 0] - com[0, 0]:+.3f} m in x, {status} -> {args.out}")
    return 0
