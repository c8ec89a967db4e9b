"""What a comparison writes: ``results.csv``, ``summary.md``, ``convergence.png`` and ``best_grid.mp4``.

Everything here reads the run result documents of :mod:`crawlies.optim.compare` (their traces of
(rollouts, wall seconds, best so far)); nothing re-runs an optimizer. Matplotlib and the renderer are
imported inside the functions that need them.
"""

from __future__ import annotations

import csv
import io
import itertools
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

if TYPE_CHECKING:
    from crawlies.optim.compare import RunSpec
    from crawlies.optim.compare_config import CompareConfig

log = logging.getLogger(__name__)

RESULT_COLUMNS = ("optimizer", "creature", "task", "seed", "rollouts", "wall_seconds", "best_fitness", "status")
#: Points of the common grids the convergence curves are drawn on.
_GRID_POINTS = 201
#: Frames per second of best_grid.mp4 and the pixel size of each of its cells.
VIDEO_FPS, VIDEO_CELL = 25, (240, 180)


# -- reading traces -----------------------------------------------------------------------------------------
def _trace(doc: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rollouts, wall seconds, best so far) of a run; best is NaN before a finite value was seen."""
    rows = doc.get("trace") or []
    if not rows:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    r, w, b = zip(*rows, strict=True)
    best = np.array([math.nan if v is None else v for v in b], dtype=np.float64)
    return np.asarray(r, dtype=np.float64), np.asarray(w, dtype=np.float64), best


def best_at(doc: Mapping[str, Any], rollouts: float) -> tuple[float, float]:
    """(best fitness, wall seconds) at the last trace record within ``rollouts``; NaNs when none is."""
    r, w, b = _trace(doc)
    k = int(np.searchsorted(r, rollouts, side="right")) - 1
    return (float(b[k]), float(w[k])) if k >= 0 else (math.nan, math.nan)


def rollouts_to(doc: Mapping[str, Any], target: float, budget: int) -> float:
    """Rollouts at the first trace record whose best reaches ``target`` within ``budget`` (NaN: never)."""
    r, _, b = _trace(doc)
    hit = np.flatnonzero((b >= target) & (r <= budget))
    return float(r[hit[0]]) if hit.size else math.nan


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


# -- how sure a lead is ---------------------------------------------------------------------------------------
#: Largest number of splits the exact rank test enumerates (C(20, 10) = 184,756); beyond, the normal approximation.
_EXACT_SPLITS = 200_000


@dataclass(frozen=True)
class RankTest:
    """Two samples of final fitness compared by ranks (no assumption about their distributions).

    Attributes:
        a12: Vargha and Delaney's A: the probability that a random run of the first sample beats a random
            run of the second (ties count half); 0.5 is no difference, 1.0 the first beats the second always.
        p: Two-sided Mann–Whitney U p-value: exact (every split of the pooled runs, ties as midranks) up to
            200,000 splits, else the normal approximation with tie correction (scipy).
        smallest_p: The smallest ``p`` samples of these sizes can give at all, ``2 / C(n + m, n)``.
    """

    a12: float
    p: float
    smallest_p: float


def rank_test(a: Sequence[float], b: Sequence[float]) -> RankTest:
    """Compare samples ``a`` and ``b`` (finite values) by ranks; NaN fields when either is empty."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n, m = x.size, y.size
    if n == 0 or m == 0:
        return RankTest(math.nan, math.nan, math.nan)
    from scipy.stats import mannwhitneyu, rankdata

    a12 = float(((x[:, None] > y[None, :]).sum() + 0.5 * (x[:, None] == y[None, :]).sum()) / (n * m))
    splits = math.comb(n + m, n)
    ranks = rankdata(np.concatenate([x, y]))  # ties get their midrank
    centre = n * m / 2.0
    observed = abs(ranks[:n].sum() - n * (n + 1) / 2.0 - centre)
    if splits <= _EXACT_SPLITS:
        chosen = np.fromiter(itertools.chain.from_iterable(itertools.combinations(range(n + m), n)),
                             dtype=np.int64, count=splits * n).reshape(splits, n)
        u = ranks[chosen].sum(axis=1) - n * (n + 1) / 2.0
        p = float(np.mean(np.abs(u - centre) >= observed - 1e-9))
    else:
        p = float(mannwhitneyu(x, y, alternative="two-sided", method="asymptotic").pvalue)
    return RankTest(a12=a12, p=min(1.0, p), smallest_p=_smallest_p(n, m))


def _smallest_p(n: int, m: int) -> float:
    """The smallest two-sided rank-test p samples of sizes ``n`` and ``m`` allow: ``2 / C(n + m, n)``."""
    return min(1.0, 2.0 / math.comb(n + m, n))


# -- summary -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SummaryRow:
    """One optimizer on one creature × task, over its seeds.

    Attributes:
        optimizer, creature, task, controller: Which.
        runs: Seeds run.
        failed: Runs recorded as failed.
        median, q25, q75: Of the best fitness at the budget over the runs that finished (NaN: none).
        target: The fitness of "rollouts to target".
        reached: Finished runs whose best reached ``target`` within the budget.
        rollouts_to_target: Median rollouts to reach it over those (NaN: none did).
        wall_seconds: Median wall time of a run [s].
        nudged_median: Median over the finished runs of their best genome's nudged median fitness (the
            compare's ``robustness_copies``; NaN: not computed).
        finals: The finished runs' best fitness at the budget (finite ones), the sample of the rank tests.
    """

    optimizer: str
    creature: str
    task: str
    controller: str
    runs: int
    failed: int
    median: float
    q25: float
    q75: float
    target: float
    reached: int
    rollouts_to_target: float
    wall_seconds: float
    nudged_median: float = math.nan
    finals: tuple[float, ...] = ()


def _nudged(doc: Mapping[str, Any]) -> float:
    r = doc.get("robustness")
    v = r.get("median") if isinstance(r, Mapping) else None
    return math.nan if v is None else float(v)


def _groups(specs: Sequence[RunSpec], runs: Sequence[Mapping[str, Any]]):
    groups: dict[tuple[str, str, str], list[tuple[RunSpec, Mapping]]] = {}
    for spec, doc in zip(specs, runs, strict=True):
        groups.setdefault((spec.creature, spec.task, spec.optimizer), []).append((spec, doc))
    return groups


def _finals(config: CompareConfig, members) -> list[float]:
    return [best_at(doc, config.budget)[0] for _, doc in members if doc["status"] == "ok"]


def _targets(config: CompareConfig, groups) -> dict[tuple[str, str], float]:
    targets = {}
    for creature in config.creatures:
        for task in config.tasks:
            if config.target is not None:
                targets[creature, task] = float(config.target)
                continue
            ga = [v for v in _finals(config, groups.get((creature, task, "ga"), [])) if math.isfinite(v)]
            every = [v for o in config.optimizers for v in _finals(config, groups[creature, task, o])
                     if math.isfinite(v)]
            pool = ga or every
            targets[creature, task] = float(np.median(pool)) if pool else math.nan
    return targets


def summarize(config: CompareConfig, specs: Sequence[RunSpec], runs: Sequence[Mapping[str, Any]]) -> list[SummaryRow]:
    """One :class:`SummaryRow` per optimizer × creature × task, in plan order."""
    groups = _groups(specs, runs)
    targets = _targets(config, groups)
    rows = []
    for (creature, task, optimizer), members in groups.items():
        finals = np.array([v for v in _finals(config, members) if math.isfinite(v)])
        target = targets[creature, task]
        ok = [doc for _, doc in members if doc["status"] == "ok"]
        raw = [rollouts_to(doc, target, config.budget) for doc in ok] if math.isfinite(target) else []
        hits = np.array([h for h in raw if math.isfinite(h)])
        walls = [float(doc["wall_seconds"]) for _, doc in members]
        nudged = [v for v in (_nudged(doc) for doc in ok) if math.isfinite(v)]
        q25, median, q75 = np.percentile(finals, [25, 50, 75]) if finals.size else (math.nan,) * 3
        rows.append(SummaryRow(
            optimizer=optimizer, creature=creature, task=task, controller=members[0][0].controller,
            runs=len(members), failed=len(members) - len(ok), median=float(median), q25=float(q25), q75=float(q75),
            target=target, reached=int(hits.size), rollouts_to_target=float(np.median(hits)) if hits.size else math.nan,
            wall_seconds=float(np.median(walls)) if walls else math.nan,
            nudged_median=float(np.median(nudged)) if nudged else math.nan,
            finals=tuple(float(v) for v in finals),
        ))
    return rows


def _fmt(v: float, digits: int = 3) -> str:
    return "—" if not math.isfinite(v) else f"{v:.{digits}f}"


def winners(config: CompareConfig, rows: Sequence[SummaryRow]) -> dict[tuple[str, str], SummaryRow]:
    """The row with the highest median best fitness per creature × task (ties: fewer rollouts to target)."""
    best: dict[tuple[str, str], SummaryRow] = {}
    for row in rows:
        if not math.isfinite(row.median):
            continue
        key = (row.creature, row.task)
        current = best.get(key)
        speed = row.rollouts_to_target if math.isfinite(row.rollouts_to_target) else math.inf
        if current is None or row.median > current.median or (
                row.median == current.median and speed < (current.rollouts_to_target or math.inf)):
            best[key] = row
    return best


def mean_ranks(config: CompareConfig, rows: Sequence[SummaryRow]) -> dict[str, float]:
    """Each optimizer's mean rank (1 = best median) over the creature × task pairs; unfinished ranks last."""
    ranks: dict[str, list[float]] = {o: [] for o in config.optimizers}
    for creature in config.creatures:
        for task in config.tasks:
            cell = [r for r in rows if r.creature == creature and r.task == task]
            order = sorted(cell, key=lambda r: -r.median if math.isfinite(r.median) else math.inf)
            for k, r in enumerate(order):
                ranks[r.optimizer].append(k + 1.0)
    return {o: float(np.mean(v)) for o, v in ranks.items() if v}


def verdict(config: CompareConfig, rows: Sequence[SummaryRow]) -> str:
    """One or two sentences: who won where, and overall by mean rank."""
    wins = winners(config, rows)
    if not wins:
        return "No run finished, so there is no winner."
    counts: dict[str, int] = {}
    for row in wins.values():
        counts[row.optimizer] = counts.get(row.optimizer, 0) + 1
    ranks = mean_ranks(config, rows)
    leader = min(ranks, key=lambda o: (ranks[o], -counts.get(o, 0)))
    pairs = len(config.creatures) * len(config.tasks)
    where = "; ".join(f"{c}/{t}: **{r.optimizer}** ({_fmt(r.median)})" for (c, t), r in wins.items())
    most = max(counts.values())
    tops = sorted((o for o in counts if counts[o] == most), key=lambda o: ranks[o])
    if len(tops) == 1:
        who = f"**{tops[0]}** won {most} of {pairs}"
    else:
        names = ", ".join(f"**{o}**" for o in tops[:-1]) + f" and **{tops[-1]}**"
        who = f"No optimizer won more pairs than the others: {names} each won {most} of {pairs}"
    return (f"{who} creature × task pairs by median best fitness at the budget "
            f"({where}); by mean rank over all pairs **{leader}** comes first ({ranks[leader]:.2f}).")


def _seeds_for(alpha: float) -> int:
    """The fewest runs per optimizer with which a two-sided rank test can reach ``p < alpha``."""
    k = 1
    while _smallest_p(k, k) >= alpha:
        k += 1
    return k


def separation(config: CompareConfig, rows: Sequence[SummaryRow], alpha: float = 0.05) -> str:
    """How sure each pair's lead is: the winner against the runner-up by a rank test, in a sentence or three."""
    wins = winners(config, rows)
    parts, tests = [], []
    for (creature, task), winner in wins.items():
        rest = sorted((r for r in rows if r.creature == creature and r.task == task and r is not winner
                       and r.finals), key=lambda r: -r.median)
        if not rest or not winner.finals:
            continue
        test = rank_test(winner.finals, rest[0].finals)
        tests.append(test)
        parts.append(f"{creature}/{task}: {winner.optimizer} over {rest[0].optimizer}, A12 {test.a12:.2f}, "
                     f"p {test.p:.3f}")
    if not tests:
        return ""
    text = ("How sure each lead is (the winner's runs against the runner-up's, Mann–Whitney U, two-sided; A12: "
            "the chance that a winner's run beats a runner-up's): " + "; ".join(parts) + ". ")
    if all(t.smallest_p >= alpha for t in tests):
        k = _seeds_for(alpha)
        text += (f"With {len(config.seeds)} seed(s) per optimizer no rank test can go below p = "
                 f"{min(t.smallest_p for t in tests):.3f}, so none of these leads is significant at {alpha:g}, "
                 f"whatever the medians say; {k} seeds each would allow p = {_smallest_p(k, k):.3f}.")
    else:
        sure, n = sum(t.p < alpha for t in tests), len(tests)
        if sure == 0:
            text += f"No lead has p < {alpha:g}: with these runs, each could be chance."
        else:
            which = "All" if sure == n else f"{sure} of"
            text += (f"{which} {n} leads have p < {alpha:g} (uncorrected for the {n} tests)"
                     + ("." if sure == n else "; the others could be chance."))
    return text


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
    lines.append("- `calls.json`: the calls above (when, runs done, wall time, load average)")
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
            text = _fmt(row.median)
            cells.append(f"**{text}**" if wins.get((c, t)) is row else text)
        out.append(f"| {optimizer} | {config.controller_of(optimizer)} | " + " | ".join(cells)
                   + f" | {ranks.get(optimizer, math.nan):.2f} |")
    return out


def _detail_table(config: CompareConfig, rows: Sequence[SummaryRow]) -> list[str]:
    if not rows:
        return []
    r0 = rows[0]
    target = _fmt(r0.target)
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
        out.append(f"| {r.optimizer} | {_fmt(r.median)} | [{_fmt(r.q25)}, {_fmt(r.q75)}] | {versus} "
                   f"| {_fmt(r.nudged_median)} "
                   f"| {r.reached}/{ok} | "
                   f"{_fmt(r.rollouts_to_target, 0)} | {_fmt(r.wall_seconds, 1)} | {r.failed}/{r.runs} |")
    return [*out, ""]


# -- convergence.png ------------------------------------------------------------------------------------------
def _curves(docs: Sequence[Mapping], grid: np.ndarray, axis: int) -> np.ndarray:
    """Best so far of every run on ``grid`` (axis 0: rollouts, 1: wall seconds), shape (runs, grid)."""
    traced = [doc for doc in docs if doc.get("trace")]
    out = np.full((len(traced), grid.size), np.nan)
    for i, doc in enumerate(traced):
        trace = _trace(doc)
        x, b = trace[axis], trace[2]
        k = np.searchsorted(x, grid, side="right") - 1
        out[i] = np.where(k >= 0, b[np.maximum(k, 0)], np.nan)
    return out


def plot_convergence(config: CompareConfig, specs: Sequence[RunSpec], runs: Sequence[Mapping[str, Any]],
                     path: str | os.PathLike[str]) -> Path:
    """Best fitness vs rollouts (left) and vs wall time (right), one row per creature × task, one line per
    optimizer (median over seeds; a line starts once every seed has a record) with its interquartile band."""
    from matplotlib.figure import Figure

    groups = _groups(specs, runs)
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
    for (creature, task, optimizer), members in _groups(specs, runs).items():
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
