"""The committed optimizer comparison (benchmarks/comparison) reproduces at HEAD: seed 0 of every optimizer on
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
