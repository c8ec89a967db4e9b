"""What a comparison's numbers say: each run's best so far at a budget, the summary per optimizer × creature ×
task over seeds, rank tests of how sure a lead is, and the verdict in words.

Everything here reads the run result documents of :mod:`crawlies.optim.compare` (their traces of
(rollouts, wall seconds, best so far), and the package versions each was made with);
:mod:`crawlies.optim.compare_report` writes the files.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from crawlies.optim.versions import describe_versions, recorded_versions

if TYPE_CHECKING:
    from crawlies.optim.compare import RunSpec
    from crawlies.optim.compare_config import CompareConfig


# -- reading traces -----------------------------------------------------------------------------------------
def trace_arrays(doc: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rollouts, wall seconds, best so far) of a run; best is NaN before a finite value was seen."""
    rows = doc.get("trace") or []
    if not rows:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    r, w, b = zip(*rows, strict=True)
    best = np.array([math.nan if v is None else v for v in b], dtype=np.float64)
    return np.asarray(r, dtype=np.float64), np.asarray(w, dtype=np.float64), best


def best_at(doc: Mapping[str, Any], rollouts: float) -> tuple[float, float]:
    """(best fitness, wall seconds) at the last trace record within ``rollouts``; NaNs when none is."""
    r, w, b = trace_arrays(doc)
    k = int(np.searchsorted(r, rollouts, side="right")) - 1
    return (float(b[k]), float(w[k])) if k >= 0 else (math.nan, math.nan)


def rollouts_to(doc: Mapping[str, Any], target: float, budget: int) -> float:
    """Rollouts at the first trace record whose best reaches ``target`` within ``budget`` (NaN: never)."""
    r, _, b = trace_arrays(doc)
    hit = np.flatnonzero((b >= target) & (r <= budget))
    return float(r[hit[0]]) if hit.size else math.nan


def version_sets(runs: Sequence[Mapping[str, Any]]) -> list[tuple[dict[str, str | None], int]]:
    """The distinct sets of package versions the runs were made with, each with its number of runs, in order of
    first appearance (an empty set: runs that record none, written before crawlies recorded versions)."""
    counts: dict[tuple, int] = {}
    for doc in runs:
        key = tuple(recorded_versions(doc).items())
        counts[key] = counts.get(key, 0) + 1
    return [(dict(key), n) for key, n in counts.items()]


def versions_text(runs: Sequence[Mapping[str, Any]]) -> str:
    """One sentence for ``summary.md``: the package versions every run was made with, or each set and its runs."""
    sets = version_sets(runs)
    if not sets:
        return ""
    if len(sets) == 1:
        versions = sets[0][0]
        if not versions:
            return "Package versions: not recorded (the runs were made before crawlies recorded them)."
        return f"Package versions (every run): {describe_versions(versions)}."
    parts = [f"{n} run(s) with {describe_versions(v)}" if v else f"{n} run(s) recording none" for v, n in sets]
    return ("**Runs made with different package versions are mixed in these tables** (`--mixed-versions`): "
            + "; ".join(parts) + ".")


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


def group_runs(specs: Sequence[RunSpec], runs: Sequence[Mapping[str, Any]]):
    """The runs by (creature, task, optimizer), each a list of (spec, result document) in plan order."""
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
    groups = group_runs(specs, runs)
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


def format_value(v: float, digits: int = 3) -> str:
    """``v`` with ``digits`` decimals, or a dash when it is not finite."""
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
    where = "; ".join(f"{c}/{t}: **{r.optimizer}** ({format_value(r.median)})" for (c, t), r in wins.items())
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
