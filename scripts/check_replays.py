"""Replay every committed benchmark run's ``best.json`` on the CPU and check it gives its logged fitness bit for bit.

    python scripts/check_replays.py                         # every best.json under benchmarks/, a table on stdout
    python scripts/check_replays.py --out benchmarks/replays.md --jobs 2
    python scripts/check_replays.py --smoke                 # the first three files (tests)

A run logged on another device (a GPU run) is replayed too, but its fitness is only reported: float32 rounding
differs between devices, so only the CPU runs are held to bit equality. Exit status 1 when a CPU run differs.
The 3D gait tasks' body-frame fit uses NumPy's SVD (LAPACK), whose last bits differ between NumPy releases:
a run replays bit for bit under the NumPy it was logged with.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import warp as wp

ROOT = Path(__file__).resolve().parents[1]


def replay_one(path: str) -> dict:
    """One file's logged and replayed fitness (replayed on the CPU)."""
    from crawlies.replays import replay

    doc = json.loads(Path(path).read_text())
    start = time.perf_counter()
    result = replay(path, device="cpu")
    return {
        "path": path,
        "device": str(doc.get("device", "cpu")),
        "logged": result.logged_fitness,
        "replayed": result.fitness,
        "seconds": time.perf_counter() - start,
    }


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def report(rows: list[dict], command: str) -> str:
    """The results page: device, commit, command, table, reading."""
    cpu = [r for r in rows if r["device"] == "cpu"]
    same = [r for r in cpu if r["replayed"] == r["logged"]]
    other = [r for r in rows if r["device"] != "cpu"]
    lines = [
        "# Replays of the committed benchmark runs",
        "",
        f"- date: {datetime.date.today().isoformat()}",
        f"- device: CPU ({platform.processor() or platform.machine()}), Python {platform.python_version()}, "
        f"NumPy {np.__version__}, Warp {wp.config.version}",
        f"- commit: {_commit()}",
        f"- command: `{command}`",
        "",
        f"**{len(same)} of {len(cpu)} CPU runs replay to their logged fitness bit for bit**; "
        f"{len(other)} runs logged on another device are replayed on the CPU and listed for reference.",
        "",
        "| run | logged on | logged fitness | replayed on the CPU | equal |",
        "|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: r["path"]):
        equal = "yes" if r["replayed"] == r["logged"] else ("no" if r["device"] == "cpu" else "n/a (device)")
        lines.append(f"| {r['path']} | {r['device']} | {r['logged']!r} | {r['replayed']!r} | {equal} |")
    lines += [
        "",
        "Reading: a CPU run that does not replay bit for bit means the physics, a controller or a task's formula",
        "changed since the run was logged; a refactor of the rollout paths must leave every row equal.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", default=str(ROOT / "benchmarks"), help="folder searched for best.json files")
    parser.add_argument("--out", help="write the results page here (Markdown)")
    parser.add_argument("--jobs", type=int, default=1, help="replay in this many processes")
    parser.add_argument("--smoke", action="store_true", help="only the first three files")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs: expected >= 1, got {args.jobs}")
    files = sorted(str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)
                   for p in Path(args.root).rglob("best.json"))
    if args.smoke:
        files = files[:3]
    if not files:
        print(f"no best.json under {args.root}", file=sys.stderr)
        return 1
    start = time.perf_counter()
    rows: list[dict] = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for i, row in enumerate(pool.map(replay_one, [str(ROOT / f) if not Path(f).is_absolute() else f
                                                      for f in files]), 1):
            row["path"] = files[i - 1]
            rows.append(row)
            elapsed = time.perf_counter() - start
            eta = elapsed / i * (len(files) - i)
            mark = "=" if row["replayed"] == row["logged"] else ("DIFFERS" if row["device"] == "cpu" else "~")
            print(f"[{i}/{len(files)} eta {eta:.0f}s] {mark} {row['path']}: {row['replayed']!r}", file=sys.stderr)
    command = "python scripts/check_replays.py" + (f" --out {args.out}" if args.out else "") + \
        (f" --jobs {args.jobs}" if args.jobs != 1 else "") + (" --smoke" if args.smoke else "")
    page = report(rows, command)
    if args.out:
        Path(args.out).write_text(page)
    bad = [r for r in rows if r["device"] == "cpu" and r["replayed"] != r["logged"]]
    cpu = sum(r["device"] == "cpu" for r in rows)
    print(f"{cpu - len(bad)} of {cpu} CPU runs replay bit for bit ({len(rows) - cpu} from other devices)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
