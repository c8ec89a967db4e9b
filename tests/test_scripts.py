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
