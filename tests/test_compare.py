"""The comparison harness: outputs, resuming (between runs and inside one), failures, configuration, the script."""

from __future__ import annotations

import csv
import math
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from crawlies import cli
from crawlies.optim import compare as cmp
from crawlies.optim.compare import CompareConfig, compare, config_from_table, execute_run, plan_runs
from crawlies.optim.compare_report import RESULT_COLUMNS

REPO = Path(__file__).resolve().parents[1]
#: A tiny matrix: two optimizers × one creature × two seeds, a few batches each.
TINY = CompareConfig(optimizers=("ga", "nlopt:LN_BOBYQA"), creatures=("quadruped-2d",), seeds=(0, 1), budget=24,
                     seconds=0.2, checkpoints=3, video=False, device="cpu",
                     sections={"ga": {"population": 6}, "nlopt": {"population": 3}})


def _rendering_available() -> bool:
    from crawlies.render import RenderError
    from crawlies.render.context import open_offscreen

    try:
        open_offscreen(16, 16).delete()
    except RenderError:
        return False
    return True


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_cli_compare_writes_all_four_outputs(tmp_path, capsys):
    """`crawlies compare` on a tiny budget writes results.csv, summary.md, convergence.png and best_grid.mp4."""
    config = tmp_path / "compare.toml"
    config.write_text('optimizers = ["ga", "cmaes"]\nseeds = [0, 1]\n[ga]\npopulation = 6\n')
    out = tmp_path / "out"
    code = cli.main(["compare", "--config", str(config), "--out", str(out), "--creatures", "quadruped-2d",
                     "--budget", "24", "--seconds", "0.2", "--checkpoints", "3", "--device", "cpu"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "done  ga / quadruped-2d / walk / seed 0" in captured.err and "won" in captured.out
    rows = _rows(out / "results.csv")
    assert tuple(rows[0]) == RESULT_COLUMNS and len(rows) == 2 * 2 * 3
    assert {r["status"] for r in rows} == {"ok"} and {r["rollouts"] for r in rows} == {"8", "16", "24"}
    summary = (out / "summary.md").read_text()
    assert "crawlies compare --config" in summary and "| cmaes |" in summary and "won" in summary
    assert (out / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if _rendering_available():
        assert (out / "best_grid.mp4").stat().st_size > 1000
    else:
        assert not (out / "best_grid.mp4").exists()


def test_interrupted_compare_resumes_without_redoing_finished_runs(tmp_path):
    """A compare stopped after its first run continues with the rest on rerun, and ends as an uninterrupted one."""
    out = tmp_path / "interrupted"

    def stop_after_first(event):
        if event.kind == "done":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        compare(TINY, out=out, progress=stop_after_first)
    finished = [Path(s.result_path) for s in plan_runs(TINY, out) if Path(s.result_path).exists()]
    assert len(finished) == 1
    stamp = finished[0].stat().st_mtime_ns
    events = []
    result = compare(TINY, out=out, progress=events.append)
    assert [e.kind for e in events] == ["skip", "done", "done", "done"]
    assert result.ran == 3 and result.skipped == 1 and finished[0].stat().st_mtime_ns == stamp
    fresh = compare(TINY, out=tmp_path / "fresh")
    columns = ("optimizer", "seed", "rollouts", "best_fitness", "status")
    assert [[r[c] for c in columns] for r in _rows(out / "results.csv")] == [
        [r[c] for c in columns] for r in _rows(tmp_path / "fresh" / "results.csv")]
    assert fresh.ran == 4


def test_failing_run_is_recorded_and_the_rest_go_on(tmp_path, monkeypatch):
    """A run that raises is recorded as failed (status column, summary); the others finish; retry_failed reruns it."""
    from crawlies.optim.nlopt_opt import NLoptOptimizer

    def broken(self) -> None:
        raise ValueError("nlopt: broken on purpose (test)")

    monkeypatch.setattr(NLoptOptimizer, "_setup", broken)
    config = replace(TINY, seeds=(0,))
    result = compare(config, out=tmp_path)
    status = {d["spec"]["optimizer"]: d["status"] for d in result.runs}
    assert status == {"ga": "ok", "nlopt:LN_BOBYQA": "failed"}
    assert "broken on purpose" in result.runs[1]["message"]
    assert {r["status"] for r in _rows(tmp_path / "results.csv") if r["optimizer"] == "ga"} == {"ok"}
    assert "## Failed runs" in (tmp_path / "summary.md").read_text()
    assert compare(config, out=tmp_path).ran == 0
    assert compare(config, out=tmp_path, retry_failed=True).ran == 1


def test_a_budget_below_the_first_batch_is_a_failed_run_that_says_why(tmp_path):
    """A run whose budget cannot pay for the optimizer's first batch evaluates nothing: it is recorded as
    failed with the reason (not as an empty "ok"), and the report lists it among the failed runs."""
    config = replace(TINY, optimizers=("ga",), seeds=(0,), budget=5, checkpoints=1)  # population 6
    result = compare(config, out=tmp_path)
    (doc,) = result.runs
    assert doc["status"] == "failed" and doc["best_genome"] is None and doc["rollouts"] == 0
    assert "budget of 5 rollouts is smaller than the optimizer's first batch" in doc["message"]
    assert "## Failed runs" in (tmp_path / "summary.md").read_text()


def test_a_controller_the_optimizer_cannot_evolve_is_refused_before_any_run():
    """NLopt, CMA-ES and the gradient optimizer need the CPG's vector genome: the config says so up front."""
    with pytest.raises(ValueError, match=r"controllers: nlopt:LN_BOBYQA = 'opcodes': optimizer 'nlopt:LN_BOBYQA' "
                                         r"evolves cpg or gait controllers, got controller 'opcodes'"):
        replace(TINY, controllers={"nlopt:LN_BOBYQA": "opcodes"})
    assert replace(TINY, controllers={"ga": "trees"}).controller_of("ga") == "trees"


def test_run_resumes_from_its_own_checkpoint(tmp_path, monkeypatch):
    """A run killed mid-way resumes from its checkpoint and ends with the uninterrupted trace."""
    config = replace(TINY, seeds=(0,), optimizers=("nlopt:LN_BOBYQA",), budget=30, checkpoint_seconds=1e-9)
    spec = plan_runs(config, tmp_path / "a")[0]
    full = execute_run(plan_runs(config, tmp_path / "b")[0])
    saves = []
    original = cmp._CheckpointSaver.__call__

    def crash_after_three(self, progress):
        original(self, progress)
        saves.append(progress.record.iteration)
        if len(saves) == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(cmp._CheckpointSaver, "__call__", crash_after_three)
    with pytest.raises(KeyboardInterrupt):
        execute_run(spec)
    assert spec.checkpoint_path.exists() and not Path(spec.result_path).exists()
    monkeypatch.setattr(cmp._CheckpointSaver, "__call__", original)
    resumed = execute_run(spec)
    assert resumed["resumed"] and not spec.checkpoint_path.exists()
    assert [(r, b) for r, _, b in resumed["trace"]] == [(r, b) for r, _, b in full["trace"]]
    assert resumed["best_genome"] == full["best_genome"]


def test_configuration_errors_name_the_key_and_the_allowed_ones(tmp_path, capsys):
    """Unknown keys, sections, fields, optimizers: ValueErrors listing the allowed ones; the CLI prints one line."""
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['bugdet'\]; allowed: \[.*'budget'"):
        config_from_table({"bugdet": 10})
    with pytest.raises(ValueError, match=r"\[ga\]: unknown key\(s\) \['populaton'\]; allowed: \[.*'population'"):
        config_from_table({"ga": {"populaton": 10}})
    with pytest.raises(ValueError, match=r"optimizers: unknown \['nlopt:LN_FOO'\]; allowed: \[.*'nlopt:LN_BOBYQA'"):
        config_from_table({"optimizers": ["nlopt:LN_FOO"]})
    with pytest.raises(ValueError, match="seeds"):
        config_from_table({"seeds": []})
    bad = tmp_path / "bad.toml"
    bad.write_text("wokers = 2\n")
    assert cli.main(["compare", "--config", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.toml" in err and "allowed" in err


def test_tasks_take_options_and_a_robust_run_is_scored_as_its_median(tmp_path, capsys):
    """``tasks`` entries take ``:key=value`` options: a robust walk's runs live in their own folder, and each
    best fitness is the median over its genome and nudged copies, recomputed here with a plain evaluator;
    the plain walk keeps its folder name. A malformed option is a one-line error naming the allowed keys."""
    import numpy as np

    from crawlies.creatures.format import load_creature
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.tasks import ROBUST_SEED, Task
    from crawlies.optim.genomes import perturbed_copies
    from crawlies.optim.problem import ControllerProblem

    config = replace(TINY, optimizers=("ga",), seeds=(0,), tasks=("walk", "walk:robust_copies=2"))
    compare(config, out=tmp_path)
    runs = {s.task: s for s in plan_runs(config, tmp_path)}
    assert Path(runs["walk"].result_path).parent.parent.name == "walk"
    assert Path(runs["walk:robust_copies=2"].result_path).parent.parent.name == "walk_robust_copies_2"
    doc = cmp.read_result(runs["walk:robust_copies=2"])
    assert doc["status"] == "ok"
    plain = Evaluator(load_creature("quadruped-2d"), Task("walk"), seconds=config.seconds, device="cpu")
    problem = ControllerProblem(plain, "opcodes")
    best = problem.decode(problem.genome_from_json(doc["best_genome"]))
    copies = plain.evaluate([best, *perturbed_copies(best, 2, 1e-3, seed=ROBUST_SEED)]).fitness
    assert doc["best_fitness"] == float(np.median(copies)) != copies[0]  # not the genome's own fitness
    with pytest.raises(ValueError, match=r"tasks: .*'robust_copies'"):
        config_from_table({"tasks": ["walk:robust=2"]})
    assert cli.main(["compare", "--tasks", "walk:robust_copies=x", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robust_copies: expected a number" in err


def test_sections_fill_counts_with_the_budget():
    """Counts a section leaves out become the budget; [nlopt] applies to every NLopt algorithm, its own section wins."""
    from crawlies.optim.compare import optimizer_config
    from crawlies.optim.parameter_problem import REFINEMENT_SETTINGS

    config = config_from_table({"budget": 500, "optimizers": ["ga", "hybrid", "nlopt:LN_SBPLX", "nlopt:LN_BOBYQA"],
                                "nlopt": {"population": 5}, "nlopt:LN_BOBYQA": {"population": 2},
                                "hybrid": {"ga": {"population": 12}}})
    assert optimizer_config(config, "ga").generations == 500
    assert optimizer_config(config, "nlopt:LN_SBPLX").population == 5
    assert optimizer_config(config, "nlopt:LN_BOBYQA").population == 2
    hybrid = optimizer_config(config, "hybrid")
    assert hybrid.ga.population == 12 and hybrid.ga.generations == 500 and hybrid.gradient == REFINEMENT_SETTINGS
    assert config.controller_of("ga") == "opcodes" and config.controller_of("nlopt:LN_SBPLX") == "cpg"


def test_run_comparison_script_smoke(tmp_path):
    """scripts/run_comparison.py --smoke writes a comparison whose summary quotes its command."""
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import run_comparison
    finally:
        sys.path.remove(str(REPO / "scripts"))
    assert run_comparison.main(["--smoke", "--out", str(tmp_path)]) == 0
    summary = (tmp_path / "summary.md").read_text()
    assert "python scripts/run_comparison.py --smoke" in summary and (tmp_path / "results.csv").exists()


def test_worker_processes_give_the_serial_results(tmp_path):
    """workers=2 runs in spawned processes and writes the same results as one process (CPU)."""
    serial = compare(TINY, out=tmp_path / "serial")
    parallel = compare(replace(TINY, workers=2), out=tmp_path / "parallel")
    assert parallel.ran == 4
    assert [(d["trace"][-1][0], d["best_fitness"]) for d in parallel.runs] == [
        (d["trace"][-1][0], d["best_fitness"]) for d in serial.runs]


def test_a_full_disk_during_compare_is_one_line_saying_how_to_continue(tmp_path, capsys, monkeypatch):
    """An OS error mid-compare (disk full) ends with one line naming it and the way on, exit code 1."""
    import errno

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(cmp, "compare", full)
    code = cli.main(["compare", "--out", str(tmp_path / "out"), "--creatures", "quadruped-2d", "--budget", "24"])
    err = capsys.readouterr().err.strip()
    assert code == 1
    assert err == ("crawlies: error: [Errno 28] No space left on device; finished runs are saved: once that is "
                   "fixed, rerun the same command to continue")


def test_each_best_is_rescored_nudged_and_summarized(tmp_path):
    """Every finished run's best genome is re-scored with nudged copies: with a nudge of 0 they reproduce the
    logged best fitness exactly (deterministic rollouts); the summary's column is the median of the runs'
    medians; a rerun with other settings re-scores without redoing any run, and 0 copies leaves it out."""
    import numpy as np

    from crawlies.optim.compare_summary import summarize

    exact = compare(replace(TINY, robustness_copies=3, robustness_sigma=0.0), out=tmp_path / "exact")
    for doc in exact.runs:
        r = doc["robustness"]
        assert r["copies"] == 3 and r["sigma"] == 0.0 and r["fitness"] == [doc["best_fitness"]] * 3

    out = tmp_path / "nudged"
    config = replace(TINY, robustness_copies=5, robustness_sigma=0.05)
    result = compare(config, out=out)
    medians = {}
    for doc in result.runs:
        fitness = doc["robustness"]["fitness"]
        assert len(fitness) == 5 and doc["robustness"]["median"] == float(np.median(fitness))
        assert fitness != [doc["best_fitness"]] * 5  # a 5 % nudge moves a 0.2 s walk
        medians.setdefault(doc["spec"]["optimizer"], []).append(doc["robustness"]["median"])
    for row in result.summary:
        assert row.nudged_median == float(np.median(medians[row.optimizer]))
    summary = (out / "summary.md").read_text()
    assert "| best nudged (median) |" in summary and "re-scored 5 times" in summary

    again = compare(replace(config, robustness_copies=2), out=out)
    assert again.ran == 0 and [len(d["robustness"]["fitness"]) for d in again.runs] == [2] * 4
    off = compare(replace(config, robustness_copies=0), out=tmp_path / "off")
    assert all("robustness" not in d for d in off.runs)
    assert all(math.isnan(r.nudged_median) for r in summarize(off.config, plan_runs(off.config, off.out), off.runs))
    assert "re-scored" not in (tmp_path / "off" / "summary.md").read_text()


def test_bad_robustness_settings_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(ValueError, match="robustness_copies: expected an integer >= 0"):
        replace(TINY, robustness_copies=-1)
    with pytest.raises(ValueError, match="robustness_sigma: expected a finite relative size >= 0"):
        replace(TINY, robustness_sigma=float("nan"))
    code = cli.main(["compare", "--out", str(tmp_path / "x"), "--robustness-sigma", "-1"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "robustness_sigma" in err


def test_a_failing_rescoring_keeps_the_runs_and_the_report(tmp_path, monkeypatch, caplog):
    """If the nudged re-scoring raises, the runs are still written and the report still comes out, its
    column empty; the next compare re-scores them."""

    def broken(*args, **kwargs):
        raise RuntimeError("device lost")

    config = replace(TINY, seeds=(0,), robustness_copies=2)
    monkeypatch.setattr(cmp, "robustness", broken)
    result = compare(config, out=tmp_path)
    assert result.ran == 2 and all(d["status"] == "ok" and "robustness" not in d for d in result.runs)
    assert all(math.isnan(r.nudged_median) for r in result.summary) and (tmp_path / "summary.md").exists()
    assert "device lost" in caplog.text
    monkeypatch.undo()
    again = compare(config, out=tmp_path)
    assert again.ran == 0 and all(len(d["robustness"]["fitness"]) == 2 for d in again.runs)


def _brute_force_p(a, b):
    """Two-sided permutation p of the difference in rank sums, every relabelling listed the slow way."""
    import itertools

    pooled = list(a) + list(b)
    ranks = [sum(1.0 for w in pooled if w < v) + (sum(1.0 for w in pooled if w == v) + 1) / 2 for v in pooled]
    n, total = len(a), sum(ranks)
    mean = n * total / len(pooled)
    observed = abs(sum(ranks[:n]) - mean)
    hits = splits = 0
    for chosen in itertools.combinations(range(len(pooled)), n):
        splits += 1
        hits += abs(sum(ranks[i] for i in chosen) - mean) >= observed - 1e-9
    return hits / splits


def test_rank_test_matches_scipy_exact_and_a_brute_force_permutation_with_ties():
    """The leads a comparison reports: A12 is the pairwise win rate, p the exact two-sided Mann–Whitney p
    (scipy's exact method without ties; a brute-force relabelling with ties), and the smallest p follows
    from the sample sizes alone; larger samples fall back to scipy's normal approximation."""
    import numpy as np
    from scipy.stats import mannwhitneyu

    from crawlies.optim.compare_summary import rank_test

    rng = np.random.default_rng(3)
    for n, m in [(3, 3), (4, 2), (5, 7), (8, 8)]:
        a, b = rng.normal(0.3, 1.0, n), rng.normal(0.0, 1.0, m)
        t = rank_test(a, b)
        assert t.p == pytest.approx(mannwhitneyu(a, b, alternative="two-sided", method="exact").pvalue, abs=1e-12)
        assert t.a12 == pytest.approx(np.mean([x > y for x in a for y in b]))
        assert t.smallest_p == pytest.approx(min(1.0, 2 / math.comb(n + m, n)))
    tied_a, tied_b = [1.0, 2.0, 2.0, 3.0], [2.0, 0.5, 0.5]
    t = rank_test(tied_a, tied_b)
    assert t.p == pytest.approx(_brute_force_p(tied_a, tied_b), abs=1e-12)
    assert t.a12 == pytest.approx((9 + 0.5 * 2) / 12)
    sure = rank_test([3.0, 4.0, 5.0], [0.0, 1.0, 2.0])
    assert (sure.a12, sure.p, sure.smallest_p) == (1.0, pytest.approx(0.1), pytest.approx(0.1))
    big_a, big_b = rng.normal(1.0, 1.0, 15), rng.normal(0.0, 1.0, 15)
    assert rank_test(big_a, big_b).p == pytest.approx(
        mannwhitneyu(big_a, big_b, alternative="two-sided", method="asymptotic").pvalue)
    assert math.isnan(rank_test([], [1.0]).p)


def test_summary_says_how_sure_each_lead_is(tmp_path):
    """summary.md tests the winner against the runner-up and every row against the leader; with 2 seeds it
    says that no lead can be significant, with enough runs it counts the leads below 0.05."""
    import numpy as np

    from crawlies.optim.compare_summary import SummaryRow, separation

    result = compare(TINY, out=tmp_path / "out")
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "How sure each lead is" in summary and "| leader vs it (A12, p) |" in summary
    assert "With 2 seed(s) per optimizer no rank test can go below p = 0.333" in summary
    assert "4 seeds each would allow p = 0.029" in summary
    assert "| leader |" in summary

    def row(optimizer, finals):
        return SummaryRow(optimizer=optimizer, creature="c", task="walk", controller="cpg", runs=len(finals),
                          failed=0, median=float(np.median(finals)), q25=0.0, q75=0.0, target=0.0, reached=0,
                          rollouts_to_target=0.0, wall_seconds=0.0, finals=tuple(finals))

    config = replace(TINY, creatures=("c",), seeds=tuple(range(5)))
    rows = [row("ga", [5.0, 6, 7, 8, 9]), row("nlopt:LN_BOBYQA", [0.0, 1, 2, 3, 4])]
    text = separation(config, rows)
    assert "c/walk: ga over nlopt:LN_BOBYQA, A12 1.00, p 0.008" in text and "All 1 leads have p < 0.05" in text
    rows[1] = row("nlopt:LN_BOBYQA", [0.0, 1, 2, 3, 10])
    assert "No lead has p < 0.05: with these runs, each could be chance." in separation(config, rows)
    pairs = replace(config, creatures=("c", "d"))
    rows += [replace(r, creature="d") for r in (row("ga", [5.0, 6, 7, 8, 9]), row("cmaes", [0.0, 1, 2, 3, 4]))]
    assert "1 of 2 leads have p < 0.05 (uncorrected for the 2 tests); the others could be chance." in separation(
        pairs, rows)
    assert len(result.summary) == 2


def test_verdict_names_every_optimizer_tied_for_most_wins():
    """Three optimizers winning one pair each is a tie, not a win for the one the mean rank puts first."""
    from crawlies.optim.compare_summary import SummaryRow, verdict

    def row(optimizer, creature, median):
        return SummaryRow(optimizer=optimizer, creature=creature, task="walk", controller="cpg", runs=1, failed=0,
                          median=median, q25=median, q75=median, target=0.0, reached=0, rollouts_to_target=0.0,
                          wall_seconds=0.0, finals=(median,))

    config = replace(TINY, optimizers=("ga", "cmaes"), creatures=("a", "b"))
    tied = [row("ga", "a", 2.0), row("cmaes", "a", 1.0), row("ga", "b", 1.0), row("cmaes", "b", 3.0)]
    assert verdict(config, tied).startswith("No optimizer won more pairs than the others: **ga** and **cmaes** "
                                            "each won 1 of 2 creature × task pairs")
    sole = [row("ga", "a", 2.0), row("cmaes", "a", 1.0), row("ga", "b", 4.0), row("cmaes", "b", 3.0)]
    assert verdict(config, sole).startswith("**ga** won 2 of 2 creature × task pairs")


def _load_json(path: Path):
    import json

    return json.loads(path.read_text())


def _write_json(path: Path, doc) -> None:
    import json

    path.write_text(json.dumps(doc) + "\n")


def test_every_run_records_its_package_versions_and_the_summary_shows_them(tmp_path, capsys):
    """Each run file and each call of calls.json records crawlies, warp, numpy, cmaes, nlopt and Python's versions
    (those of the process that did it), and summary.md and the CLI's table say which versions made every run."""
    import cmaes
    import nlopt
    import numpy as np
    import warp as wp

    import crawlies
    from crawlies.optim.versions import PACKAGES, package_versions

    out = tmp_path / "out"
    code = cli.main(["compare", "--out", str(out), "--optimizers", "ga", "--creatures", "quadruped-2d", "--seeds", "0",
                     "--budget", "12", "--seconds", "0.2", "--checkpoints", "2", "--device", "cpu", "--no-video",
                     "--robustness-copies", "0"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    here = package_versions()
    assert set(here) == set(PACKAGES) == {"crawlies", "warp", "numpy", "cmaes", "nlopt", "python"}
    assert (here["crawlies"], here["warp"], here["numpy"]) == (crawlies.__version__, wp.__version__, np.__version__)
    assert (here["cmaes"], here["nlopt"], here["python"]) == (cmaes.__version__, nlopt.__version__,
                                                              sys.version.split()[0])
    doc = _load_json(out / "runs" / "quadruped-2d" / "walk" / "ga" / "seed_0.json")
    assert {name: doc[f"{name}_version"] for name in PACKAGES} == here
    assert _load_json(out / "calls.json")[-1]["versions"] == here
    line = (f"Package versions (every run): crawlies {here['crawlies']}, warp {here['warp']}, numpy {here['numpy']}, "
            f"cmaes {here['cmaes']}, nlopt {here['nlopt']}, Python {here['python']}.")
    assert line in (out / "summary.md").read_text().splitlines() and line in captured.out.splitlines()


def test_runs_of_other_versions_are_refused_in_one_table_unless_mixed_versions(tmp_path, capsys):
    """A directory whose finished runs were made with other package versions than the runs still to do is refused
    in one line naming the package, both versions and the file; --mixed-versions puts them in one table and the
    summary lists each set. The check is done before any run (nothing new is written)."""
    from crawlies.optim.compare import MixedVersionsError
    from crawlies.optim.versions import package_versions

    config = replace(TINY, optimizers=("ga",), seeds=(0,), robustness_copies=0)
    out = tmp_path / "out"
    compare(config, out=out)
    first = out / "runs" / "quadruped-2d" / "walk" / "ga" / "seed_0.json"
    _write_json(first, {**_load_json(first), "numpy_version": "1.0.0"})
    numpy = package_versions()["numpy"]
    with pytest.raises(MixedVersionsError, match=rf"^compare: runs made with different package versions \(numpy "
                       rf"1\.0\.0 in runs/quadruped-2d/walk/ga/seed_0\.json, {numpy} here \(the runs still to do\)\): "
                       r"pass --mixed-versions"):
        compare(replace(config, seeds=(0, 1)), out=out)
    assert not (out / "runs" / "quadruped-2d" / "walk" / "ga" / "seed_1.json").exists()
    assert compare(config, out=out).ran == 0  # nothing to do: one finished run mixes with nothing

    from crawlies.optim.compare_report import config_toml

    (tmp_path / "compare.toml").write_text(config_toml(config))
    args = ["compare", "--config", str(tmp_path / "compare.toml"), "--out", str(out), "--seeds", "0,1"]
    code = cli.main(args)
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert f"numpy 1.0.0 in runs/quadruped-2d/walk/ga/seed_0.json, {numpy} here" in err
    assert cli.main([*args, "--mixed-versions"]) == 0
    summary = (out / "summary.md").read_text()
    assert "**Runs made with different package versions are mixed in these tables**" in summary
    assert "1 run(s) with crawlies" in summary and ", numpy 1.0.0," in summary and f", numpy {numpy}," in summary
    assert "--mixed-versions" in summary  # the command quoted


def test_run_files_from_before_versions_were_recorded_load_as_unknown(tmp_path):
    """A run file without version fields still loads: alone it makes a table whose summary says the versions were
    not recorded, and beside runs that record versions it is refused unless mixed_versions is given."""
    from crawlies.optim.compare import MixedVersionsError
    from crawlies.optim.compare_summary import versions_text
    from crawlies.optim.versions import PACKAGES

    config = replace(TINY, optimizers=("ga",), robustness_copies=0)
    out = tmp_path / "out"
    result = compare(config, out=out)
    for spec in plan_runs(config, out):
        path = Path(spec.result_path)
        _write_json(path, {k: v for k, v in _load_json(path).items() if k.removesuffix("_version") not in PACKAGES})
    again = compare(config, out=out)
    assert again.ran == 0 and [d["best_fitness"] for d in again.runs] == [d["best_fitness"] for d in result.runs]
    assert versions_text(again.runs) in (out / "summary.md").read_text()
    assert versions_text(again.runs) == ("Package versions: not recorded (the runs were made before crawlies "
                                         "recorded them).")
    with pytest.raises(MixedVersionsError, match=r"seed_0\.json records no package versions \(written before "
                       r"crawlies recorded them\), here \(the runs still to do\): crawlies "):
        compare(replace(config, seeds=(0, 1, 2)), out=out)
    mixed = compare(replace(config, seeds=(0, 1, 2)), out=out, mixed_versions=True)
    assert mixed.ran == 1 and "2 run(s) recording none" in (out / "summary.md").read_text()


def test_a_checkpoint_written_under_other_versions_is_not_resumed(tmp_path, monkeypatch, caplog):
    """A run's checkpoint records the versions; one written under other versions is set aside (the run starts
    afresh, and its result file is then all of one set of versions)."""
    config = replace(TINY, seeds=(0,), optimizers=("nlopt:LN_BOBYQA",), budget=30, checkpoint_seconds=1e-9)
    spec = plan_runs(config, tmp_path)[0]
    original = cmp._CheckpointSaver.__call__

    def crash_after_two(self, progress):
        original(self, progress)
        if progress.record.iteration == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(cmp._CheckpointSaver, "__call__", crash_after_two)
    with pytest.raises(KeyboardInterrupt):
        execute_run(spec)
    monkeypatch.setattr(cmp._CheckpointSaver, "__call__", original)
    saved = _load_json(spec.checkpoint_path)
    assert saved["warp_version"] and saved["numpy_version"]
    _write_json(spec.checkpoint_path, {**saved, "warp_version": "0.9.0"})
    doc = execute_run(spec)
    assert not doc["resumed"] and "unusable checkpoint (written with warp 0.9.0 (here " in caplog.text
