"""Every benchmark script's smoke mode runs (the scripts themselves are thin; logic lives in packages)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("script", ["bench_sim.py", "bench_evolve.py", "bench_robustness.py"])
def test_smoke_mode(script, tmp_path):
    """`python scripts/<script> --smoke` exits 0 and prints a result line."""
    args = [sys.executable, str(ROOT / "scripts" / script), "--smoke"]
    if script in ("bench_evolve.py", "bench_robustness.py"):
        args += ["--out", str(tmp_path)]
    res = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip()
    if script == "bench_robustness.py":  # both walk tasks tabulated for the first creature
        summary = (tmp_path / "summary.md").read_text()
        assert "| worm-2d | walk |" in summary and "| worm-2d | walk, loop weight 40 |" in summary, summary


@pytest.mark.parametrize("controller", ["opcodes", "trees"])
def test_diag_generation_runs_on_the_cpu(controller):
    """scripts/diag_generation.py times a generation's phases and a real GA run; a tiny CPU run prints them."""
    args = [sys.executable, str(ROOT / "scripts" / "diag_generation.py"), "--device", "cpu", "--populations", "8",
            "--seconds", "0.002", "--repeats", "1", "--generations", "2", "--controller", controller]
    res = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.splitlines()
    assert any(line.startswith("phases n=     8 unrolled") for line in lines), res.stdout
    evolve = [line for line in lines if line.startswith(f"evolve n=     8 {controller} ")]
    # one time per generation: the random start and the 2 after it
    assert len(evolve) == 1 and len(evolve[0].split(":")[-1].split()) == 3, res.stdout


def test_probe_wave_gaits_scores_a_grid_and_rejects_non_chains():
    """probe_wave_gaits.py scores its gait grid on snake-3d; a creature without chain rails is a one-line error."""
    script = str(ROOT / "scripts" / "probe_wave_gaits.py")
    res = subprocess.run([sys.executable, script, "--seconds", "0.05", "--frequencies", "1,6", "--top", "3"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = res.stdout.splitlines()
    assert lines[0].startswith("snake-3d: 288 hand-designed wave gaits"), res.stdout  # 2 x 6 x 4 x 2 x 3
    rows = [line for line in lines if line.startswith("| 1 |") or line.startswith("| 6 |")]
    assert len(rows) == 3, res.stdout
    walked = [float(r.split("|")[6]) for r in rows]
    assert walked == sorted(walked, reverse=True)
    bad = subprocess.run([sys.executable, script, "--creature", "worm-2d"], capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "expected a 3D chain creature" in bad.stderr and "Traceback" not in bad.stderr
