"""Re-measure the run times that README.md and docs/ quote, and append them to a results page.

    python scripts/bench_readme.py [--runs demo,quadruped-3d] [--device cpu] [--out benchmarks/readme-timings.md]
    python scripts/bench_readme.py --smoke          # seconds: tiny budgets, nothing written

Each run is one CLI command, timed from outside as a user would time it (wall clock, and the CPU seconds of
the command and its children, which a machine shared with other jobs inflates less):

- ``demo``: ``crawlies demo`` (quadruped-3d, natural-walk, gait controller, 64 × 80 × 10 s, then its video,
  plots and gait report), printed output kept;
- a built-in's name: ``crawlies evolve --creature NAME --seed 1`` at the default budget (op-codes, walk,
  64 × 250 × 10 s), the body lengths its best walked kept.

Every run starts from an empty directory (compiled kernels are cached by Warp, so the first run of a session
may include compiles; the page says which runs came first). ``--out`` appends one section per invocation —
date, device, load, commit, versions, the command, a table — so the page is a log; its reading is written by
hand above the sections.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

from bench_args import append_section, commit, cpu_name

ROOT = Path(__file__).resolve().parents[1]
SMOKE_EVOLVE = ["--generations", "1", "--population", "4", "--seconds", "0.2"]


def _command(run: str, device: str, out: Path, smoke: bool) -> list[str]:
    if run == "demo":  # its default run directory, under the fresh working directory, as a user's first demo
        return ["crawlies", "demo", "--device", device, *(["--quick"] if smoke else [])]
    return ["crawlies", "evolve", "--creature", run, "--seed", "1", "--device", device, "--out", str(out), "--quiet",
            *(SMOKE_EVOLVE if smoke else [])]




def _gpu_name(device: str) -> str | None:
    if not device.startswith("cuda"):
        return None
    res = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                         text=True, check=False)
    return res.stdout.strip().splitlines()[0] if res.returncode == 0 and res.stdout.strip() else "CUDA device"


def _versions() -> str:
    from importlib.metadata import PackageNotFoundError, version

    parts = [f"Python {platform.python_version()}"]
    for name in ("crawlies", "warp-lang", "numpy"):
        try:
            parts.append(f"{name} {version(name)}")
        except PackageNotFoundError:
            parts.append(f"{name} ?")
    return ", ".join(parts)


def time_run(run: str, device: str, work: Path, smoke: bool) -> dict:
    """Run one command in a fresh directory under ``work`` and return its wall and CPU seconds, output and
    result."""
    cwd = work / run
    cwd.mkdir()
    out = cwd / "out"
    cmd = _command(run, device, out, smoke)
    # The CLI as the package's entry point, so the measured process is the one a user starts.
    argv = [sys.executable, "-m", "crawlies", *cmd[1:]]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = os.getloadavg()
    start = time.perf_counter()
    res = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, check=False,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode != 0:
        raise SystemExit(f"bench_readme: {' '.join(cmd)} failed ({res.returncode}):\n{res.stderr[-3000:]}")
    if run == "demo":
        listed = [line.split()[-1] for line in res.stdout.splitlines() if line.strip().startswith("run directory")]
        out = cwd / listed[0]
    best = json.loads((out / "best.json").read_text())
    score = best.get("score", {})
    return {
        "run": run,
        "command": " ".join(cmd).replace(str(out), "OUT"),
        "wall": wall,
        "cpu": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
        "load": load,
        "fitness": best.get("fitness"),
        "body_lengths": score.get("body_lengths"),
        "stdout": res.stdout.replace(str(out), "OUT"),
    }


def section(results: list[dict], device: str, argv: list[str]) -> str:
    """The markdown section one invocation appends to the page."""
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    gpu = _gpu_name(device)
    cores = os.cpu_count()
    lines = [
        f"## {now}, {gpu or 'CPU'}, commit {commit(ROOT)}",
        "",
        f"- device: {gpu + ' (host CPU: ' + cpu_name() + ')' if gpu else cpu_name()}, {cores} cores "
        f"seen by the OS",
        f"- versions: {_versions()}",
        f"- command: `python scripts/bench_readme.py {' '.join(argv)}`",
        "- load average (1, 5, 15 min) when each run started: "
        + "; ".join(f"{r['run']} {r['load'][0]:.2f} / {r['load'][1]:.2f} / {r['load'][2]:.2f}" for r in results),
        "",
        "| run | command (OUT: a fresh directory) | wall [s] | CPU [s] | fitness | body lengths |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in results:
        bl = "–" if r["body_lengths"] is None else f"{r['body_lengths']:.2f}"
        fit = "–" if r["fitness"] is None else f"{r['fitness']:.3f}"
        lines.append(f"| {r['run']} | `{r['command']}` | {r['wall']:.1f} | {r['cpu']:.1f} | {fit} | {bl} |")
    for r in results:
        if r["run"] == "demo":
            lines += ["", "What the demo printed:", "", "```", r["stdout"].rstrip(), "```"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--runs", default="demo,quadruped-3d", help="comma-separated: demo and/or built-in names")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, help="results page to append a section to (created if missing)")
    ap.add_argument("--smoke", action="store_true", help="tiny budgets (seconds); prints the section only")
    ap.add_argument("--keep", type=Path, help="keep the run directories here (default: a temporary directory)")
    args = ap.parse_args(argv)
    runs = [r for r in args.runs.split(",") if r]
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
        results = [time_run(run, args.device, args.keep.resolve(), args.smoke) for run in runs]
    else:
        with tempfile.TemporaryDirectory(prefix="bench_readme-") as tmp:
            results = [time_run(run, args.device, Path(tmp), args.smoke) for run in runs]
    text = section(results, args.device, argv)
    if args.out is not None and not args.smoke:
        append_section(args.out, "Run times quoted in the README and docs", text)
    print(text)


if __name__ == "__main__":
    main()
