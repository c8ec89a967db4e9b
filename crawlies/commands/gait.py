"""``crawlies gait RUN_DIR | best.json | traj.npz [--out DIR]``: how a gait reads as locomotion.

Prints the gait metrics (:func:`crawlies.gait_report`) as a Markdown table and writes ``gait.json``,
``gait.md``, ``gait-diagram.png`` (footfalls per foot over time, after Hildebrand) and ``gait-path.png``
(the centre of mass seen from above, with the body's heading) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from crawlies.commands.checks import add_overwrite_flag, check_output

#: The files a run of the command writes, in --out.
OUTPUTS = ("gait.json", "gait.md", "gait-diagram.png", "gait-path.png")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "gait",
        help="measure a gait: heading, yaw, tilt, foot slip, duty factors, gait name (table, JSON, plots)",
        description="Measure the gait of a run (its best.json re-simulated) or a trajectory (.npz) in the body "
        "frame: heading error, net yaw, straightness, lateral drift, speed, tilt, each foot's duty factor, stance "
        "slip and clearance, stride frequency, phase offsets and the gait's name, cost of transport, jitter and loop "
        "error (docs/gait-metrics.md). Prints a Markdown table and writes " + ", ".join(OUTPUTS) + " into --out.",
    )
    p.add_argument("source", help="run directory, best.json, or traj.npz")
    p.add_argument("--out", default=None,
                   help="output folder (default: the run directory, or the current directory for a file)")
    add_overwrite_flag(p)
    p.add_argument("--forward", default=None, metavar="X,Y,Z",
                   help="the body's forward axis at rest (default: the creature's, else 1,0,0; a crab walking "
                   "sideways: 0,0,1)")
    p.add_argument("--settle", type=float, default=0.0,
                   help="ignore the first SETTLE seconds, the transient from rest (default 0)")
    p.add_argument("--feet", choices=("legs", "contact"), default="legs",
                   help="which nodes are feet: legs (default) the feet of the creature's legs, as the natural-gait "
                   "tasks score them (nodes in contact for a creature without legs); contact: the nodes that touch "
                   "the ground in most frames")
    p.add_argument("--device", default=None, help="cpu or cuda, for re-simulating a run (default: the run's)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from crawlies.cli import UserError
    from crawlies.creatures.gait import gait_report
    from crawlies.creatures.limbs import find_legs

    source = Path(args.source)
    out = Path(args.out) if args.out else source if source.is_dir() else Path.cwd()
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} is not a directory")
    for name in OUTPUTS:
        check_output(out / name, overwrite=args.overwrite)
    forward = _parse_forward(args.forward)
    traj, work, period = load_for_gait(args.source, device=args.device)
    feet = None
    if args.feet == "legs" and traj.creature is not None:
        feet = [leg.foot for leg in find_legs(traj.creature)] or None
    report = gait_report(traj, forward=forward, settle=args.settle, work=work, controller_period=period, feet=feet)
    print(report.to_markdown(), end="")
    write_gait_outputs(report, out, source=str(source))
    print(f"wrote {', '.join(str(out / name) for name in OUTPUTS)}")
    return 0


def write_gait_outputs(report, out: Path, *, source: str | None = None) -> list[Path]:
    """gait.json, gait.md, gait-diagram.png and gait-path.png of a report into ``out``, each written whole."""
    from crawlies.creatures.atomic import atomic_output, atomic_write_text

    out.mkdir(parents=True, exist_ok=True)
    doc = ({"source": source} if source is not None else {}) | report.to_dict()
    paths = [atomic_write_text(out / "gait.json", json.dumps(doc, indent=2, allow_nan=False) + "\n"),
             atomic_write_text(out / "gait.md", report.to_markdown())]
    for name, draw in (("gait-diagram.png", plot_gait_diagram), ("gait-path.png", plot_com_path)):
        with atomic_output(out / name) as tmp:
            draw(report, tmp)
        paths.append(out / name)
    return paths


def _parse_forward(text: str | None) -> tuple[float, float, float] | None:
    from crawlies.cli import UserError

    if text is None:
        return None
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"--forward: expected X,Y,Z such as 0,0,1, got {text!r}") from None
    return x, y, z


def load_for_gait(source: str, *, device: str | None = None):
    """(trajectory, actuator work ∫ Σ |F · v| dt [J] or None, controller period [s] or None) of a gait source.

    A run (directory or best.json) is re-simulated by :func:`crawlies.replay`, whose score carries the work
    (the trajectory does not record it); a trajectory or clip is read by the exporter's loader.
    """
    from crawlies.cli import UserError
    from crawlies.commands.export import load_gait
    from crawlies.creatures.gait import ANALYSIS_FPS

    path = Path(source)
    if path.is_dir() and not (path / "best.json").is_file():
        raise UserError(f"{source}: a run directory must contain best.json")
    if path.is_dir() or path.suffix.lower() == ".json":
        from crawlies.kernels.tasks import controller_period
        from crawlies.replays import replay

        result = replay(path, device=device, record=True, fps=ANALYSIS_FPS)
        return result.recorded(), float(result.score.work[0]), controller_period(result.program)
    traj, period = load_gait(source)
    return traj, None, period


# -- plots ----------------------------------------------------------------------------------------------------
def plot_gait_diagram(report, path) -> Path:
    """Hildebrand's gait diagram: a bar per foot where it is in stance, over time; PNG at ``path``."""
    from matplotlib.figure import Figure

    from crawlies.creatures.footfall import true_runs

    series = report.series
    times = series.times
    dt = float(times[1] - times[0])
    fig = Figure(figsize=(9.0, 1.2 + 0.45 * len(report.feet)), layout="constrained")
    ax = fig.subplots()
    for row in range(len(report.feet)):
        starts, stops = true_runs(series.stance[:, row])
        spans = [(times[a], (b - a) * dt) for a, b in zip(starts, stops, strict=True)]
        ax.broken_barh(spans, (row - 0.35, 0.7), color="0.15")
    ax.set_yticks(range(len(report.feet)), [f"{f.label} (β {f.duty_factor:.2f})" for f in report.feet])
    ax.set_ylim(len(report.feet) - 0.5, -0.5)
    ax.set_xlim(times[0], times[-1])
    ax.set_xlabel("time [s]")
    stride = "" if report.stride_frequency is None else f", stride {report.stride_frequency:.2f} Hz"
    ax.set_title(f"{report.creature}: {report.gait}{stride} (bars: foot on the ground)")
    ax.grid(axis="x", alpha=0.3)
    fig.savefig(path, dpi=100, format="png")
    return Path(path)


def plot_com_path(report, path) -> Path:
    """The COM's path seen from above (x right, z down, so a left turn is counter-clockwise; a 2D creature from
    the side) with the body's heading as arrows about every 0.5 s; PNG at ``path``."""
    import numpy as np
    from matplotlib.figure import Figure

    series = report.series
    side = 1 if report.dims == 2 else 2  # a 2D creature is seen from the side: x and height
    com, heading = series.com[:, [0, side]], series.heading[:, [0, side]]
    fig = Figure(figsize=(6.4, 6.0 if side == 2 else 3.6), layout="constrained")
    ax = fig.subplots()
    ax.plot(com[:, 0], com[:, 1], color="tab:blue", lw=1.5, label="centre of mass")
    dt = float(series.times[1] - series.times[0])
    every = np.arange(0, len(com), max(1, round(0.5 / dt)))
    # Arrows a tenth of the path's extent (at least 5 % of a body length), so that short and long paths both read.
    length = 0.1 * max(float(np.ptp(com, axis=0).max()), 0.5 * report.body_length)
    tips = com[every] + heading[every] * length
    ax.quiver(com[every, 0], com[every, 1], tips[:, 0] - com[every, 0], tips[:, 1] - com[every, 1], angles="xy",
              scale_units="xy", scale=1.0, color="tab:red", width=0.004, label="body forward axis")
    ax.update_datalim(tips)
    ax.plot(*com[0], "o", color="tab:green", label="start")
    ax.plot(*com[-1], "s", color="black", label="end")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    if side == 2:
        ax.invert_yaxis()
        ax.set_ylabel("z [m] (down: the creature's right at rest)")
    else:
        ax.set_ylabel("height [m]")
    heading_text = "n/a" if report.heading_error_deg is None else f"{report.heading_error_deg:.0f}°"
    yaw_text = "" if report.net_yaw_deg is None else f", net yaw {report.net_yaw_deg:+.0f}°"
    straight = "" if report.straightness is None else f", straightness {report.straightness:.2f}"
    ax.set_title(f"{report.creature}: heading error {heading_text}{yaw_text}{straight}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.savefig(path, dpi=100, format="png")
    return Path(path)
