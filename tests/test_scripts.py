"""Every benchmark script's smoke mode runs (the scripts themselves are thin; logic lives in packages)."""

from __future__ import annotations

import csv
import importlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    """Import ``scripts/<name>.py`` (the scripts import their siblings as top-level modules)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(ROOT / "scripts"))


@pytest.mark.parametrize("script", ["bench_sim.py", "bench_evolve.py", "bench_robustness.py", "bench_caps.py",
                                    "bench_gait.py", "check_replays.py"])
def test_smoke_mode(script, tmp_path):
    """`python scripts/<script> --smoke` exits 0 and prints a result line."""
    args = [sys.executable, str(ROOT / "scripts" / script), "--smoke"]
    if script in ("bench_evolve.py", "bench_robustness.py", "bench_caps.py", "bench_gait.py"):
        args += ["--out", str(tmp_path)]
    if script == "bench_evolve.py":
        args += ["--report-at", "0,1"]
    if script == "bench_robustness.py":
        args += ["--robust", "0,2"]
    res = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip()
    if script == "bench_robustness.py":  # both walk tasks, plain and robust, tabulated for the first creature
        summary = (tmp_path / "summary.md").read_text()
        robust = "robust 2 × 0.001"
        for task in ("walk", "walk, loop weight 40", f"walk, {robust}", f"walk, loop weight 40, {robust}"):
            assert f"| worm-2d | {task} | 0 |" in summary and f"- {task}: " in summary, summary
        assert (tmp_path / "runs" / "worm-2d-opcodes-loop0-robust2x0.001-seed0" / "best.json").exists()
    if script == "bench_evolve.py":  # a table per --report-at generation, read from each run's log.csv
        summary = (tmp_path / "summary.md").read_text()
        tables = summary.split("Best so far at generation ")
        assert [t.split(" ", 1)[0] for t in tables[1:]] == ["0", "1"], summary
        rows = [line for line in tables[0].splitlines() if line.startswith("| worm-2d |")]
        assert len(rows) == 1 and rows[0] in tables[2], summary  # generation 1 is the whole (1-generation) run
        with open(tmp_path / "runs" / "worm-2d-opcodes-s0" / "log.csv", newline="") as fh:
            first = next(csv.DictReader(fh))
        assert first["generation"] == "0"
        assert f"| worm-2d | {float(first['best_body_lengths']):.2f} |" in tables[1], summary
    if script == "bench_gait.py":  # the run is measured and tabulated, and a rerun only re-reads it
        row = (tmp_path / "runs" / "quadruped-2d-natural-walk-gait-s0" / "gait.json").read_text()
        assert '"stance_slip"' in row and "| quadruped-2d | natural-walk | gait | 0 |" in res.stdout
        again = subprocess.run(args, capture_output=True, text=True, timeout=600)
        assert again.returncode == 0 and (tmp_path / "runs" / "quadruped-2d-natural-walk-gait-s0" /
                                          "gait.json").read_text() == row
    if script == "bench_caps.py":  # every cap and seed of the first creature, and a mean per cap
        summary = (tmp_path / "summary.md").read_text()
        for cap in ("none", "1 ×", "0.5 ×", "0.25 ×"):
            assert f"| quadruped-2d | {cap} | 0 |" in summary and f"| quadruped-2d | {cap} | 1 |" in summary, summary
        assert summary.count("| quadruped-2d |") == 12, summary


def test_the_evolving_benchmarks_keep_the_budget_of_their_recorded_results():
    """bench_robustness and bench_caps evolve for the generations their recorded summaries were made with
    (the GA's default then), not the GA's current default, so the commands in those files still reproduce them."""
    bench_args = _script("bench_args")
    from crawlies.optim.ga import GAConfig

    g = bench_args.RECORDED_GENERATIONS
    assert g != GAConfig().generations
    assert bench_args.creatures_and_budget("a,b", False, g) == (["a", "b"], {"generations": g})
    assert bench_args.creatures_and_budget("a,b", True, g) == (["a"], bench_args.SMOKE_BUDGET)
    for summary in ("caps/summary.md", "robustness/summary.md", "robustness/robust/summary.md"):
        head = (ROOT / "benchmarks" / summary).read_text().splitlines()[2]
        assert f"(then 64 × {g} generations)" in head, summary


def test_bench_caps_violence_is_the_acceleration_percentile():
    """bench_caps' violence: a node in free fall accelerates at g at every step; one jolt leaves the 99th
    percentile alone."""
    violence = _script("bench_caps").violence
    dt, g = 1e-3, 9.81
    t = np.arange(1000) * dt
    fall = np.stack([np.zeros_like(t), -0.5 * g * t**2, np.zeros_like(t)], -1)[:, None, :]
    assert violence(fall, dt) == pytest.approx(g, rel=1e-6)
    fall[500, 0, 0] += 1e-3  # one 1000 m/s² jolt (and its two neighbours): under 1 % of the samples
    assert violence(fall, dt) == pytest.approx(g, rel=1e-6)


@pytest.mark.parametrize("controller", ["opcodes", "trees"])
def test_diag_generation_runs_on_the_cpu(controller):
    """scripts/diag_generation.py times a generation's phases and a real GA run; a tiny CPU run prints them."""
    args = [sys.executable, str(ROOT / "scripts" / "diag_generation.py"), "--device", "cpu", "--populations", "8",
            "--seconds", "0.002", "--repeats", "1", "--generations", "3", "--controller", controller]
    # op-codes: the real run also timed with time-limited checkpoints (and kernels built with line information,
    # which the CPU ignores); trees: with writes deferred and synchronous
    limited = controller == "opcodes"
    extra = ["--checkpoint-seconds", "5", "--lineinfo"] if limited else ["--writes-ab", "1", "--model-kernel-ms", "5"]
    res = subprocess.run(args + extra, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.splitlines()
    assert any(line.startswith("phases n=     8 unrolled") for line in lines), res.stdout
    evolve = [line for line in lines if line.startswith(f"evolve n=     8 {controller} ")]
    # one time per generation: the random start and the generations after it
    assert len(evolve) == 1 + limited and all(len(e.split(":")[-1].split()) == 4 for e in evolve), res.stdout
    if limited:
        assert evolve[1].startswith("evolve n=     8 opcodes checkpoint_seconds=5 per-generation"), res.stdout
    else:  # generations 2 and 3 of one run each way
        head = "writes n=     8 trees (modelled 5 ms kernel) median per-generation wall over 2 generations: deferred "
        assert any(line.startswith(head) and " ms, synchronous " in line for line in lines), res.stdout


def test_bench_checkpoint_sizes_and_times_both_checkpoint_formats():
    """scripts/bench_checkpoint.py reports both formats' checkpoint sizes and encoding times per trace length:
    format 1's grows with the trace, format 2's does not."""
    import re

    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_checkpoint.py"), "--generations", "3,300",
                          "--population", "8", "--repeats", "1"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    pattern = r"generations, 8 genomes: format 1 +(\d+) kB encoded in .* ms; format 2 +(\d+) kB in .* per generation"
    sizes = [tuple(map(int, m.groups())) for m in map(re.compile(pattern).search, res.stdout.splitlines()) if m]
    assert len(sizes) == 2, res.stdout
    (short_1, short_2), (long_1, long_2) = sizes
    assert long_1 > 10 * short_1 and long_2 == short_2, sizes


def test_bench_stability_times_both_eigensolves_and_they_agree():
    """scripts/bench_stability.py: a small bar stays on the dense path, a larger one takes Lanczos, and both
    give the forced dense eigensolve's largest stable step."""
    import re

    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_stability.py"), "--cells", "20,90",
                          "--repeats", "1"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.splitlines()
    assert len(lines) == 2, res.stdout
    assert lines[0].startswith("    84 nodes    265 springs: as run (dense) "), res.stdout
    assert lines[1].startswith("   364 nodes   1175 springs: as run (bound) "), res.stdout
    for line in lines:
        rel = re.search(r"relative difference (\S+)\)$", line)
        assert rel and float(rel.group(1)) < 1e-3, line


def test_probe_wave_gaits_scores_chain_and_radial_grids_and_rejects_other_bodies():
    """probe_wave_gaits.py scores its grid on snake-3d (chain) and starfish-3d (radial), best first; a legged or
    2D creature is a one-line error."""
    script = str(ROOT / "scripts" / "probe_wave_gaits.py")
    for creature, head in (("snake-3d", "snake-3d (chain): 288 hand-designed gaits"),  # 2 x 6 x 1 x 4 x 2 x 3
                           ("starfish-3d", "starfish-3d (radial): 480 hand-designed gaits")):  # 2 x 5 x 2 x 4 x 2 x 3
        res = subprocess.run([sys.executable, script, "--creature", creature, "--seconds", "0.05",
                              "--frequencies", "1,6", "--top", "3"], capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr[-2000:]
        lines = res.stdout.splitlines()
        assert lines[0].startswith(head), res.stdout
        rows = [line for line in lines if line.startswith("| 1 |") or line.startswith("| 6 |")]
        assert len(rows) == 3, res.stdout
        walked = [float(r.split("|")[7]) for r in rows]
        assert walked == sorted(walked, reverse=True)
    for creature in ("worm-2d", "quadruped-3d"):
        bad = subprocess.run([sys.executable, script, "--creature", creature], capture_output=True, text=True,
                             timeout=600)
        assert bad.returncode == 2 and "expected a 3D chain" in bad.stderr and "Traceback" not in bad.stderr


def test_constraints_pin_every_requirement_inside_its_range(tmp_path):
    """scripts/constraints.txt (what setup installs) pins each of pyproject's run and test requirements within
    the range pyproject allows; a malformed line or a package pinned twice is an error naming the line."""
    import tomllib

    from packaging.requirements import Requirement

    from crawlies.commands.doctor import canonical, tested_versions

    pins = tested_versions(ROOT)
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    for text in project["dependencies"] + project["optional-dependencies"]["test"]:
        req = Requirement(text)
        assert canonical(req.name) in pins, f"{req.name} ({text}) is not pinned in scripts/constraints.txt"
        assert req.specifier.contains(pins[canonical(req.name)], prereleases=True), (
            f"constraints.txt pins {req.name}=={pins[canonical(req.name)]}, outside pyproject's {text!r}")
    assert "crawlies" not in pins
    (tmp_path / "scripts").mkdir()
    for body, needle in (("numpy==2.4.6\nnumpy>=2\n", ":2: expected NAME==VERSION"),
                         ("numpy==2.4.6\n# note\nNumPy==2.4.6\n", ":3: NumPy is pinned twice")):
        (tmp_path / "scripts" / "constraints.txt").write_text(body)
        with pytest.raises(ValueError, match=needle):
            tested_versions(tmp_path)


def test_sanitize_cuda_paths_agree_with_the_fused_kernel(device):
    """scripts/sanitize_cuda.py (the driver compute-sanitizer runs) finds every forward path of the device
    agreeing with the fused kernel, op-codes, trees and CPG, with finite gradients; on a GPU this includes
    both tiled layouts on a batch that leaves a block partly empty."""
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "sanitize_cuda.py"), "--device", device, "--quick"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    lines = [line for line in res.stdout.splitlines() if " worlds " in line]
    paths = ["unrolled", "per-step"] + (["tiled split", "tiled gather"] if device.startswith("cuda") else [])
    for controller in ("opcodes", "trees", "cpg"):
        for path in paths:
            assert any(f" {controller} " in line and f" {path} " in line and " ok (" in line and "repeat" in line
                       for line in lines), (controller, path, res.stdout)
    assert any(" gradient " in line and line.rstrip().endswith("ok") for line in lines), res.stdout
    assert "every path agrees" in res.stdout


def test_api_reference_builds(tmp_path):
    """scripts/build_api_docs.sh writes one page per module from the docstrings, the gait analysis among them."""
    res = subprocess.run(["bash", str(ROOT / "scripts" / "build_api_docs.sh"), str(tmp_path)], capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    page = (tmp_path / "crawlies" / "creatures" / "gait.html").read_text()
    assert "gait_report" in page and "heading_error" in page
    assert len(list(tmp_path.rglob("*.html"))) > 60


def _gait_row(task: str, **values) -> dict:
    row = {"task": task, "heading_error_deg": 2.0, "net_yaw_deg": 0.0, "straightness": 0.99, "stance_slip": 0.1,
           "tilt_mean_deg": 5.0, "foot_contact_share": 1.0, "foot_down_share": 1.0, "loop_error_pct": 0.1,
           "duty_min": 0.5, "duty_max": 0.6, "body_lengths": 5.0, "duration": 10.0}
    return {**row, **values}


@pytest.mark.parametrize("task, values, misses", [
    ("natural-walk", {}, []),
    ("natural-walk", {"stance_slip": 0.2, "tilt_mean_deg": 12.0}, ["slip", "tilt"]),
    ("turn-left", {"net_yaw_deg": 95.0}, []),
    ("turn-left", {"net_yaw_deg": -95.0}, ["turn"]),  # the wrong way round
    ("turn-right", {"net_yaw_deg": -95.0, "stance_slip": 0.3}, ["slip"]),
    ("turn-right", {"net_yaw_deg": -60.0}, ["turn"]),
    ("turn-left", {"net_yaw_deg": 50.0, "duration": 5.0}, []),  # 100° per 10 s
    ("run", {"body_lengths": 30.0}, []),
    ("run", {"body_lengths": 20.0, "heading_error_deg": 30.0}, ["speed", "heading"]),
])
def test_bench_gait_judges_each_task_by_its_own_targets(task, values, misses):
    """Walks by the natural walk's targets; turns by ≥ 90° per 10 s in the commanded direction, slip and tilt;
    the run by ≥ 2.5 body lengths per second, heading, slip and tilt."""
    assert _script("bench_gait").targets(_gait_row(task, **values)) == misses
