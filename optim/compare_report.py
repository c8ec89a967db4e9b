"""What a comparison writes: ``results.csv``, ``summary.md``, ``convergence.png`` and ``best_grid.mp4``.

Everything here reads the run result documents of :mod:`crawlies.optim.compare` (their traces of
(rollouts, wall seconds, best so far)) and :mod:`crawlies.optim.compare_summary`'s numbers of them; nothing
re-runs an optimizer. Matplotlib and the renderer are imported inside the functions that need them.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from crawlies.creatures.textfile import load_json_file
from crawlies.optim.compare_summary import (
    SummaryRow,
    best_at,
    format_value,
    group_runs,
    mean_ranks,
    rank_test,
    separation,
    summarize,
    trace_arrays,
    verdict,
    versions_text,
    winners,
)

if TYPE_CHECKING:
    from crawlies.optim.compare import RunSpec
    from crawlies.optim.compare_config import CompareConfig

log = logging.getLogger(__name__)

RESULT_COLUMNS = ("optimizer", "creature", "task", "seed", "rollouts", "wall_seconds", "best_fitness", "status")
#: Points of the common grids the convergence curves are drawn on.
_GRID_POINTS = 201
#: Frames per second of best_grid.mp4 and the pixel size of each of its cells.
VIDEO_FPS, VIDEO_CELL = 25, (240, 180)


def checkpoints_of(config: CompareConfig) -> list[int]:
    """The budget checkpoints of ``results.csv``."""
    k = config.checkpoints
    return sorted({max(1, round(config.budget * j / k)) for j in range(1, k + 1)})


# -- results.csv ----------------------------------------------------------------------------------------------
def results_csv(config: CompareConfig, specs: Sequence[RunSpec], runs: Sequence[Mapping[str, Any]]) -> str:
    """One row per run and budget checkpoint; empty cells before a run's first record."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(RESULT_COLUMNS)
    for spec, doc in zip(specs, runs, strict=True):
        for c in checkpoints_of(config):
            best, wall = best_at(doc, c)
            writer.writerow([spec.optimizer, spec.creature, spec.task, spec.seed, c, _cell(wall), _cell(best),
                             doc["status"]])
    return buffer.getvalue()


def _cell(v: float) -> str:
    return "" if math.isnan(v) else repr(float(v))


def summary_markdown(config: CompareConfig, rows: Sequence[SummaryRow], specs: Sequence[RunSpec],
                     runs: Sequence[Mapping[str, Any]], *, command: str | None, calls: Sequence[Mapping[str, Any]],
                     video: Path | None, notes: Sequence[str] = ()) -> str:
    """The whole ``summary.md``."""
    lines = ["# Optimizer comparison", ""]
    if command:
        lines += ["Produced by:", "", "```bash", command, "```", ""]
    run_wall = sum(float(d["wall_seconds"]) for d in runs)
    lines += [
        f"{len(config.optimizers)} optimizers × {len(config.creatures)} creatures × {len(config.tasks)} tasks × "
        f"{len(config.seeds)} seeds (seeds {', '.join(map(str, config.seeds))}) at **{config.budget} rollouts** per "
        f"run (a backward pass counts as one), {config.seconds:g} s evaluations, device "
        f"{config.device or 'automatic'}, {config.workers} worker(s). Run wall time summed over the "
        f"{len(runs)} runs: {run_wall:.0f} s{'; produced in these calls:' if calls else '.'}",
        "",
        *_calls_text(calls),
        *([""] if calls else []),
        *([text, ""] if (text := versions_text(runs)) else []),
        "Genomes: " + ", ".join(f"{o} → {config.controller_of(o)}" for o in config.optimizers) + ".",
        "",
        "## Who won",
        "",
        verdict(config, rows),
        "",
        *([sep, ""] if (sep := separation(config, rows)) else []),
        "## Median best fitness at the budget",
        "",
    ]
    lines += _overview_table(config, rows)
    lines += ["", "Bold: the best median in its column. Fitness is the task's (walk: metres travelled, higher is "
              "better). Mean rank: 1 is best.", ""]
    for creature in config.creatures:
        for task in config.tasks:
            lines += _detail_table(config, [r for r in rows if r.creature == creature and r.task == task])
    if config.robustness_copies > 0:
        lines += [f"Best nudged: each finished run's best genome re-scored {config.robustness_copies} times with every "
                  f"continuous parameter nudged by a relative {config.robustness_sigma:g} (`crawlies replay "
                  f"--perturb`), the median of those, then the median over the runs. A median best far above it "
                  "rides on chaotic contact dynamics rather than on a gait; quote both.", ""]
    failed = [(s, d) for s, d in zip(specs, runs, strict=True) if d["status"] == "failed"]
    if failed:
        lines += ["## Failed runs", ""]
        lines += [f"- {s.label}: {d.get('message', '')}" for s, d in failed]
        lines.append("")
    lines += ["## Files", "", "- `results.csv`: one row per run and budget checkpoint",
              "- `convergence.png`: best fitness vs rollouts and vs wall time (median, band: interquartile range)"]
    lines.append("- `best_grid.mp4`: each optimizer's best run (rows: creature × task)" if video else
                 "- `best_grid.mp4`: not rendered (see the log)")
    lines.append("- `runs/`: one result file per run (trace, best genome, status, the nudged copies' fitness)")
    lines.append("- `compare.toml`: the resolved configuration (`crawlies compare --config compare.toml --out DIR`)")
    lines.append("- `calls.json`: the calls above (when, runs done, wall time, load average, package versions)")
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def _overview_table(config: CompareConfig, rows: Sequence[SummaryRow]) -> list[str]:
    pairs = [(c, t) for c in config.creatures for t in config.tasks]
    wins = winners(config, rows)
    ranks = mean_ranks(config, rows)
    head = "| optimizer | genome | " + " | ".join(f"{c} / {t}" for c, t in pairs) + " | mean rank |"
    out = [head, "|" + "---|" * (len(pairs) + 3)]
    for optimizer in sorted(config.optimizers, key=lambda o: ranks.get(o, math.inf)):
        cells = []
        for c, t in pairs:
            row = next(r for r in rows if r.creature == c and r.task == t and r.optimizer == optimizer)
            text = format_value(row.median)
            cells.append(f"**{text}**" if wins.get((c, t)) is row else text)
        out.append(f"| {optimizer} | {config.controller_of(optimizer)} | " + " | ".join(cells)
                   + f" | {ranks.get(optimizer, math.nan):.2f} |")
    return out


def _detail_table(config: CompareConfig, rows: Sequence[SummaryRow]) -> list[str]:
    if not rows:
        return []
    r0 = rows[0]
    target = format_value(r0.target)
    source = "given" if config.target is not None else "the GA's median best at the budget"
    out = [f"### {r0.creature} / {r0.task}", "",
           f"Target {target} ({source}).", "",
           "| optimizer | median best | IQR [q25, q75] | leader vs it (A12, p) | best nudged (median) "
           "| reached target | rollouts to target (median) | wall per run [s] (median) | failed |",
           "|---|---|---|---|---|---|---|---|---|"]
    ordered = sorted(rows, key=lambda r: -r.median if math.isfinite(r.median) else math.inf)
    for r in ordered:
        ok = r.runs - r.failed
        if r is ordered[0]:
            versus = "leader"
        else:
            test = rank_test(ordered[0].finals, r.finals)
            versus = "—" if math.isnan(test.p) else f"{test.a12:.2f}, {test.p:.3f}"
        out.append(f"| {r.optimizer} | {format_value(r.median)} | [{format_value(r.q25)}, {format_value(r.q75)}] "
                   f"| {versus} | {format_value(r.nudged_median)} | {r.reached}/{ok} "
                   f"| {format_value(r.rollouts_to_target, 0)} | {format_value(r.wall_seconds, 1)} "
                   f"| {r.failed}/{r.runs} |")
    return [*out, ""]


# -- convergence.png ------------------------------------------------------------------------------------------
def _curves(docs: Sequence[Mapping], grid: np.ndarray, axis: int) -> np.ndarray:
    """Best so far of every run on ``grid`` (axis 0: rollouts, 1: wall seconds), shape (runs, grid)."""
    traced = [doc for doc in docs if doc.get("trace")]
    out = np.full((len(traced), grid.size), np.nan)
    for i, doc in enumerate(traced):
        trace = trace_arrays(doc)
        x, b = trace[axis], trace[2]
        k = np.searchsorted(x, grid, side="right") - 1
        out[i] = np.where(k >= 0, b[np.maximum(k, 0)], np.nan)
    return out


def plot_convergence(config: CompareConfig, specs: Sequence[RunSpec], runs: Sequence[Mapping[str, Any]],
                     path: str | os.PathLike[str]) -> Path:
    """Best fitness vs rollouts (left) and vs wall time (right), one row per creature × task, one line per
    optimizer (median over seeds; a line starts once every seed has a record) with its interquartile band."""
    from matplotlib.figure import Figure

    groups = group_runs(specs, runs)
    pairs = [(c, t) for c in config.creatures for t in config.tasks]
    fig = Figure(figsize=(14, 3.4 * len(pairs) + 0.6), layout="constrained")
    axes = fig.subplots(len(pairs), 2, squeeze=False)
    for row, (creature, task) in enumerate(pairs):
        members = {o: [d for _, d in groups[creature, task, o]] for o in config.optimizers}
        walls = [float(d["wall_seconds"]) for docs in members.values() for d in docs]
        grids = (np.linspace(0, config.budget, _GRID_POINTS), np.linspace(0, max([*walls, 1e-3]), _GRID_POINTS))
        bounds = [_panel(axes[row, col], config, members, grid, col) for col, grid in enumerate(grids)]
        low, high = min(b[0] for b in bounds), max(b[1] for b in bounds)
        if math.isfinite(low) and math.isfinite(high):
            pad = 0.05 * max(high - low, 1e-9)
            for col in range(2):
                axes[row, col].set_ylim(low - pad, high + pad)
        for col, what in enumerate(("rollouts", "wall time")):
            ax = axes[row, col]
            ax.set_xlabel("rollouts" if col == 0 else "wall time [s]")
            ax.set_ylabel("best fitness")
            ax.set_title(f"{creature} / {task}: best fitness vs {what}")
            ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", ncol=min(8, max(1, len(labels))), fontsize=8)
    from crawlies.creatures.atomic import atomic_output

    path = Path(path)
    with atomic_output(path) as tmp:  # a kill or a full disk leaves no half-written plot
        fig.savefig(tmp, dpi=110, format="png")
    return path


def _panel(ax, config: CompareConfig, members: Mapping[str, Sequence[Mapping]], grid: np.ndarray, axis: int):
    """Draw every optimizer's median and band on ``grid``; returns the (low, high) fitness worth showing
    (ignoring the first 10 % of the axis, where failed rollouts' -1000 would flatten everything)."""
    low, high = math.inf, -math.inf
    for k, optimizer in enumerate(config.optimizers):
        curves = _curves(members[optimizer], grid, axis)
        if not np.isfinite(curves).any():
            continue
        q25, med, q75 = np.percentile(curves, [25, 50, 75], axis=0)
        color, style = _style(k)
        ax.plot(grid, med, color=color, linestyle=style, label=optimizer, linewidth=1.5)
        ax.fill_between(grid, q25, q75, color=color, alpha=0.12, linewidth=0)
        late = grid >= 0.1 * grid[-1]
        finite = med[late][np.isfinite(med[late])]
        if finite.size:
            low, high = min(low, float(finite.min())), max(high, float(np.nanmax(q75)))
    return low, high


def _style(k: int) -> tuple[Any, str]:
    """Colour and line style of the k-th optimizer: ten distinct colours, then again dashed, then dotted."""
    from matplotlib import colormaps

    return colormaps["tab10"](k % 10), ("-", "--", ":")[(k // 10) % 3]


# -- best_grid.mp4 ------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class VideoGrid:
    """What best_grid.mp4 shows: each optimizer's best run (over seeds) replayed, one row per creature × task.

    Attributes:
        trajectories: One replayed trajectory per cell.
        labels: One caption per cell.
        columns: Cells per row (one per optimizer) when the grid is full, else ``None`` (the renderer chooses).
        seconds: Seconds of each replay shown (``None``: all).
        fps, cell_size: Frame rate and cell size [px] of the video.
    """

    trajectories: tuple
    labels: tuple[str, ...]
    columns: int | None
    seconds: float | None
    fps: int = VIDEO_FPS
    cell_size: tuple[int, int] = VIDEO_CELL


#: Renders a :class:`VideoGrid` to a path and returns it (``None`` when it cannot). The comparison computes
#: the grid; the caller, above this layer, supplies the renderer (``crawlies.comparison.render_best_grid``).
VideoRenderer = Callable[[VideoGrid, Path], "Path | None"]


def best_grid(config: CompareConfig, specs: Sequence[RunSpec], runs: Sequence[Mapping[str, Any]]) -> VideoGrid | None:
    """The best-grid video's cells, or ``None`` (with a logged warning) when no run has a best genome."""
    trajectories, labels = [], []
    for (creature, task, optimizer), members in group_runs(specs, runs).items():
        cell = _best_trajectory(config, members)
        if cell is not None:
            trajectories.append(cell[0])
            labels.append(f"{creature} / {task}\n{optimizer}: {cell[1]:.3f}")
    if not trajectories:
        log.warning("best_grid.mp4 skipped: no run has a best genome")
        return None
    full = len(trajectories) == len(config.optimizers) * len(config.creatures) * len(config.tasks)
    return VideoGrid(tuple(trajectories), tuple(labels), len(config.optimizers) if full else None,
                     config.video_seconds)


def _best_trajectory(config: CompareConfig, members):
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.tasks import Task
    from crawlies.optim.problem import ControllerProblem

    ok = [(spec, doc) for spec, doc in members if doc["status"] == "ok" and doc.get("best_genome") is not None]
    if not ok:
        return None
    spec, doc = max(ok, key=lambda sd: best_at(sd[1], config.budget)[0] if math.isfinite(
        best_at(sd[1], config.budget)[0]) else -math.inf)
    seconds = config.video_seconds or spec.seconds
    # A plain evaluator: the video needs the task's terrain, not its loop scoring.
    evaluator = Evaluator(load_creature(spec.creature), Task.parse(spec.task), seconds=seconds, device=spec.device)
    problem = ControllerProblem(evaluator, spec.controller)
    program = problem.decode(problem.genome_from_json(doc["best_genome"]))
    record_every = max(1, round(1.0 / (VIDEO_FPS * evaluator.options.dt)))
    trajectory, _ = evaluator.replay(program, record_every=record_every)
    return trajectory, float(doc["best_fitness"] if doc.get("best_fitness") is not None else math.nan)


# -- all of it ------------------------------------------------------------------------------------------------
def config_toml(config: CompareConfig) -> str:
    """The resolved configuration as a TOML file that ``crawlies compare --config`` takes back."""
    import tomli_w

    def drop_none(value):
        if isinstance(value, dict):
            return {k: drop_none(v) for k, v in value.items() if v is not None}
        return value

    table = drop_none(config.to_dict())
    sections = table.pop("sections", {})
    if not table.get("controllers"):
        table.pop("controllers", None)
    header = "# crawlies compare: the resolved configuration (crawlies compare --config this-file --out DIR)\n"
    return header + tomli_w.dumps({**table, **sections})


def write_reports(config: CompareConfig, specs: Sequence[RunSpec], runs: Sequence[Mapping[str, Any]], out: Path, *,
                  command: str | None = None, started: float | None = None, notes: Sequence[str] = (),
                  call: Mapping[str, Any] | None = None,
                  render_video: VideoRenderer | None = None) -> dict[str, Path]:
    """Write every output file into ``out``; returns name -> path (``video`` only when rendered, which needs
    ``render_video``).

    ``call`` (when, runs done and skipped, load average) joins the earlier calls of ``calls.json`` with
    its wall time, so ``summary.md`` states how a resumed comparison's time was spent.
    """
    from crawlies.creatures.atomic import atomic_write_text

    started = time.perf_counter() if started is None else started
    calls = _read_calls(out / "calls.json")
    files = {"config": atomic_write_text(out / "compare.toml", config_toml(config)),
             "results": atomic_write_text(out / "results.csv", results_csv(config, specs, runs))}
    files["convergence"] = plot_convergence(config, specs, runs, out / "convergence.png")
    video = None
    if not config.video:
        log.info("best_grid.mp4 skipped (video off)")
    elif render_video is None:
        log.info("best_grid.mp4 skipped (no renderer given)")
    elif (grid := best_grid(config, specs, runs)) is not None:
        video = render_video(grid, out / "best_grid.mp4")
    if video is not None:
        files["video"] = video
    rows = summarize(config, specs, runs)
    if call is not None:
        calls.append({**call, "seconds": round(time.perf_counter() - started, 1), "load_average_end": _load()})
    text = summary_markdown(config, rows, specs, runs, command=command, calls=calls, video=video, notes=notes)
    files["summary"] = atomic_write_text(out / "summary.md", text)
    if call is not None:
        files["calls"] = atomic_write_text(out / "calls.json", json.dumps(calls, indent=1) + "\n")
    return files


def _read_calls(path: Path) -> list[dict[str, Any]]:
    try:
        calls = load_json_file(path)
    except (OSError, ValueError):
        return []
    return [c for c in calls if isinstance(c, dict)] if isinstance(calls, list) else []


def _load() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def _calls_text(calls: Sequence[Mapping[str, Any]]) -> list[str]:
    lines = []
    for c in calls:
        load = ""
        if c.get("load_average") is not None:
            load = f"; 1-minute load average {c['load_average']} at the start, {c.get('load_average_end')} at the end"
        lines.append(f"- {c.get('started', '?')}: {c.get('ran', 0)} runs done, {c.get('skipped', 0)} found finished, "
                     f"{c.get('seconds', float('nan')):.0f} s wall time including reports and video{load}")
    return lines
