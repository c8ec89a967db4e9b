"""Committed benchmarks reproduce at HEAD, one reduced cell each: the evolve benchmark's 30-generation table, the
caps and the robustness benchmarks (a cell evolved again at its budget), the gait benchmarks and the motion set (a
cell's best.json replayed),
and the optimizer comparison (benchmarks/comparison): seed 0 of every optimizer on
quadruped-2d (and of the GA and CMA-ES on the other two creatures), re-run with the committed compare.toml for its
first rollouts only, gives the committed results.csv's best fitness bit for bit at every checkpoint it reaches.

A run's first rollouts do not depend on its budget (every optimizer's trace under a smaller budget is a prefix of
its trace under the full one), so the committed file's early checkpoints are a reduced-size cell of it: no second
reference file is needed. On the CPU with the package versions that made the comparison (calls.json records
them) the numbers must be equal; under other versions (NumPy's bundled LAPACK, which CMA-ES's eigendecomposition
uses, changes last bits between releases) the test is skipped, saying which versions differ.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

COMMITTED = Path(__file__).resolve().parents[1] / "benchmarks" / "comparison"
#: Rollouts each re-run gets (the committed runs had 1000): enough to reach the committed checkpoints at 50 and 100
#: rollouts with every optimizer's batches (the largest first batch, GN_CRS2_LM's and GN_ISRES's, is 120).
BUDGET = 150
#: (creature, optimizers) re-run, seed 0 each: every optimizer on the cheapest creature, and the two whose
#: numbers lead the comparison on the other two (the 3D path, and the inchworm's claws).
CELLS = (("quadruped-2d", None), ("quadruped-3d", ("ga", "cmaes")), ("inchworm-2d", ("ga", "cmaes")))


def _committed_versions() -> dict[str, str | None]:
    """The package versions that made the committed runs (every call of calls.json that did runs agrees)."""
    from crawlies.optim.versions import describe_versions

    calls = [c for c in json.loads((COMMITTED / "calls.json").read_text()) if c.get("ran")]
    found = {json.dumps(c.get("versions"), sort_keys=True) for c in calls}
    assert len(found) == 1, f"benchmarks/comparison/calls.json: runs made with different versions: {sorted(found)}"
    versions = json.loads(found.pop())
    assert versions, "benchmarks/comparison/calls.json records no package versions: regenerate the comparison"
    assert describe_versions(versions) in (COMMITTED / "summary.md").read_text()
    return versions


def _committed_best() -> dict[tuple[str, str, str, int, int], float]:
    with open(COMMITTED / "results.csv", newline="") as fh:
        return {(r["optimizer"], r["creature"], r["task"], int(r["seed"]), int(r["rollouts"])):
                float(r["best_fitness"]) if r["best_fitness"] else math.nan for r in csv.DictReader(fh)}


def test_the_committed_comparison_reproduces_its_first_rollouts(tmp_path):
    """Seed 0 re-run for 150 rollouts with the committed settings matches results.csv at 50 and 100 rollouts."""
    from dataclasses import replace

    from crawlies.optim.compare import execute_run, load_compare_config, plan_runs
    from crawlies.optim.compare_summary import best_at
    from crawlies.optim.versions import package_versions, version_differences

    drift = version_differences(_committed_versions(), package_versions())
    if drift:
        pytest.skip("benchmarks/comparison was made with other package versions, so it need not reproduce bit for "
                    "bit here: " + ", ".join(f"{n} {then} (here {now})" for n, then, now in drift))
    committed = _committed_best()
    config = load_compare_config(COMMITTED / "compare.toml")
    assert config.device == "cpu" and config.budget > BUDGET
    reduced = replace(config, seeds=(0,), budget=BUDGET, workers=1, video=False, robustness_copies=0)
    wanted = {(creature, optimizer) for creature, optimizers in CELLS for optimizer in optimizers or config.optimizers}
    differ, furthest = [], {}
    for spec in plan_runs(reduced, tmp_path):  # the runs alone: no reports
        if (spec.creature, spec.optimizer) not in wanted:
            continue
        doc = execute_run(spec)
        assert doc["status"] == "ok", f"{spec.label}: {doc['message']}"
        reached = doc["trace"][-1][0]  # checkpoints past the last record may hold a batch this budget skipped
        for rollouts in range(1, reached + 1):
            best = committed.get((spec.optimizer, spec.creature, spec.task, spec.seed, rollouts))
            if best is None:
                continue
            furthest[spec.label] = rollouts
            here = best_at(doc, rollouts)[0]
            if not here == best:
                differ.append(f"{spec.label} at {rollouts} rollouts: {here!r} here, {best!r} committed")
    assert not differ, "the committed comparison does not reproduce: " + "; ".join(differ)
    assert len(furthest) == len(wanted) and min(furthest.values()) >= 100, furthest


def test_the_evolve_benchmark_reproduces_a_cell_at_its_reduced_size(tmp_path):
    """benchmarks/evolve/results.csv is the 64 × 30 generation table (each 250-generation run of g250/ passes through
    it: its "at generation 30" column); one cell, worm-2d op-codes seed 0, evolved again for 30 generations gives
    its committed fitness bit for bit on the CPU."""
    import crawlies

    path = COMMITTED.parent / "evolve" / "results.csv"
    with path.open(newline="") as fh:
        row = next(r for r in csv.DictReader(fh) if (r["creature"], r["controller"], r["seed"]) == ("worm-2d",
                                                                                                   "opcodes", "0"))
    result = crawlies.evolve("worm-2d", task="walk", controller="opcodes", population=64, generations=30, seed=0,
                             seconds=10.0, device="cpu", out=tmp_path / "run")
    assert result.rollouts == int(row["rollouts"])
    assert result.fitness == float(row["fitness_m"])


@pytest.mark.parametrize("run", [
    "gait/runs/quadruped-2d-natural-walk-gait-s0",
    "gait/cmaes/runs/quadruped-2d-natural-walk-gait-cmaes-s0",
    "motions/quadruped-3d/runs/walk",
])
def test_a_committed_gait_cell_replays_to_its_logged_fitness(run):
    """The benchmarks that keep their genomes (the gait benchmarks, the motion set) reproduce a cell: its best.json
    replays on the CPU to the fitness it logged, bit for bit (scripts/check_replays.py does every run)."""
    from crawlies.replays import replay

    result = replay(COMMITTED.parent / run / "best.json", device="cpu")
    assert result.fitness == result.logged_fitness


def test_the_caps_benchmark_reproduces_a_cell(tmp_path):
    """benchmarks/caps/summary.md's quadruped-2d row with every muscle capped at its isometric strength (1 ×),
    seed 0, evolved again at its budget (op-codes, 64 × 30 generations, CPU), walks and works what it says (to the
    two decimals it shows)."""
    import re

    import crawlies
    from crawlies.creatures.format import load_creature

    text = (COMMITTED.parent / "caps" / "summary.md").read_text()
    committed = re.search(r"^\| quadruped-2d \| 1 × \| 0 \| ([\d.]+) \| ([\d.]+) \|", text, re.M)
    assert committed, "benchmarks/caps/summary.md: no quadruped-2d 1 × seed 0 row"
    spec = load_creature("quadruped-2d").with_muscle_caps(1.0)
    crawlies.evolve(spec, controller="opcodes", seed=0, device="cpu", generations=30, out=tmp_path / "run")
    score = crawlies.replay(tmp_path / "run", device="cpu").score
    assert (f"{float(score.body_lengths[0]):.2f}", f"{float(score.work[0]):.2f}") == committed.groups()


def test_the_robustness_benchmark_reproduces_a_cell(tmp_path):
    """benchmarks/robustness/cpg/summary.md's worm-2d walk (CPG, seed 0, 64 × 30 generations, CPU), evolved again:
    the evolved genome's body lengths and its 31 nudged copies' median are the committed ones (two decimals)."""
    import re
    import statistics

    import crawlies

    text = (COMMITTED.parent / "robustness" / "cpg" / "summary.md").read_text()
    committed = re.search(r"^\| worm-2d \| walk \| ([\d.]+) \| ([\d.]+) \|", text, re.M)
    assert committed, "benchmarks/robustness/cpg/summary.md: no worm-2d walk row"
    crawlies.evolve("worm-2d", controller="cpg", seed=0, device="cpu", generations=30, out=tmp_path / "run")
    result = crawlies.replay(tmp_path / "run", device="cpu", perturb=31, sigma=1e-6)
    nudged = statistics.median(result.perturbed.body_lengths.tolist())
    assert (f"{float(result.score.body_lengths[0]):.2f}", f"{nudged:.2f}") == committed.groups()
