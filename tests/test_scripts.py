"""Every benchmark script's smoke mode runs (the scripts themselves are thin; logic lives in packages)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("script", ["bench_sim.py", "bench_evolve.py"])
def test_smoke_mode(script, tmp_path):
    """`python scripts/<script> --smoke` exits 0 and prints a result line."""
    args = [sys.executable, str(ROOT / "scripts" / script), "--smoke"]
    if script == "bench_evolve.py":
        args += ["--out", str(tmp_path)]
    res = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip()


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
