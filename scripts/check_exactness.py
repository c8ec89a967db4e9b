"""Which forward paths give the same scores bit for bit, and how far apart the others are.

    python scripts/check_exactness.py [--device cpu|cuda:0] [--seconds 1] [--out benchmarks/exactness.md]
    python scripts/check_exactness.py --smoke      # seconds: one creature, one controller, nothing written

Every pair is evaluated on the same batch — quadruped-3d, inchworm-2d and crab-3d, each under 6 random CPG,
6 random op-code and 6 open-loop expression-tree programs (time and constants only: sensor feedback would
amplify rounding), scored on ``walk`` — and compared on fitness, height gain, work and failure flags.
On the CPU the pairs are the backends against the fused kernel and the tiled kernel's two layouts against each
other (the tiled kernel under ``warp.config.enable_cpu_blocks``); on a CUDA device, every CUDA path against the
CPU's fused kernel. ``--out`` appends one section (date, device, commit, versions, command, table).
"""

from __future__ import annotations

import argparse
import platform
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from bench_args import append_section, commit, cpu_name

ROOT = Path(__file__).resolve().parents[1]
CREATURES = ("quadruped-3d", "inchworm-2d", "crab-3d")
CONTROLLERS = ("cpg", "opcodes", "trees")
CPU_PAIRS = (("per-step", "fused"), ("unrolled", "fused"), ("tiled-split", "tiled-gather"),
             ("tiled-gather", "fused"), ("tiled-split", "fused"))
CUDA_PATHS = ("fused", "per-step", "unrolled", "tiled-gather", "tiled-split")


def programs(kind: str, spec, count: int, rng: np.random.Generator) -> list:
    """``count`` random programs of controller ``kind`` for ``spec`` (trees: open loop)."""
    from crawlies.optim.genomes import CpgConfig, CpgProgram, OpcodeProgram, TreeNode, TreeProgram

    if kind == "cpg":
        dim = CpgConfig().dimension(spec.channel_count)
        return [CpgProgram.from_vector(rng.random(dim), spec.channel_count) for _ in range(count)]
    if kind == "opcodes":
        return [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(count)]
    return [TreeProgram(tuple(TreeNode.from_list(["sin", ["mul", float(rng.uniform(1, 9)), "time"]])
                              for _ in range(spec.channel_count))) for _ in range(count)]


def scores(spec, progs: list, path: str, device: str, seconds: float) -> dict[str, np.ndarray]:
    """Fitness, height gain, work and failure flags of ``progs`` on forward ``path`` (``tiled-split`` and
    ``tiled-gather``: the tiled kernel with that layout)."""
    import crawlies.kernels.backends.tiled as tiled
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.tasks import Task

    layout = tiled.SPLIT
    if path.startswith("tiled-"):
        tiled.SPLIT = path == "tiled-split"
        path = "tiled"
    try:
        s = Evaluator(spec, Task("walk"), seconds=seconds, device=device, path=path, threads=1).evaluate(progs)
    finally:
        tiled.SPLIT = layout
    return {"fitness": s.fitness, "height_gain": s.height_gain, "work": s.work, "failed": s.failed}


def compare(pairs: list[tuple[tuple[str, str], tuple[str, str]]], creatures, controllers, seconds: float,
            count: int) -> list[dict]:
    """One row per pair ((path, device), (path, device)): whether every case is bit for bit, and the largest
    differences."""
    from crawlies.creatures.format import load_creature

    cache: dict[tuple, dict[str, np.ndarray]] = {}
    rows = []
    for a, b in pairs:
        row = {"a": a, "b": b, "cases": 0, "exact": True, "exact_work": True, "fitness": 0.0, "height_gain": 0.0,
               "work": 0.0, "work_rel": 0.0, "failed_equal": True}
        for name in creatures:
            spec = load_creature(name)
            for kind in controllers:
                progs = programs(kind, spec, count, np.random.default_rng(0))
                got = {}
                for path, device in (a, b):
                    key = (name, kind, path, device)
                    if key not in cache:
                        cache[key] = scores(spec, progs, path, device, seconds)
                    got[path, device] = cache[key]
                x, y = got[a], got[b]
                row["cases"] += 1
                row["exact"] &= all(np.array_equal(x[f], y[f]) for f in ("fitness", "height_gain", "failed"))
                row["exact_work"] &= bool(np.array_equal(x["work"], y["work"]))
                row["failed_equal"] &= bool(np.array_equal(x["failed"], y["failed"]))
                for f in ("fitness", "height_gain", "work"):
                    row[f] = max(row[f], float(np.abs(x[f] - y[f]).max()))
                rel = np.abs(x["work"] - y["work"]) / np.maximum(np.abs(y["work"]), 1e-12)
                row["work_rel"] = max(row["work_rel"], float(rel.max()))
        rows.append(row)
    return rows




def section(rows: list[dict], device: str, seconds: float, argv: list[str], creatures, controllers) -> str:
    """The markdown section one invocation appends to the page."""
    import warp as wp

    from crawlies.kernels.backends.tiled import SPLIT

    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    where = wp.get_device(device).name if device.startswith("cuda") else cpu_name()
    lines = [
        f"## {now}, {device} ({where}), commit {commit(ROOT)}",
        "",
        f"- versions: Python {platform.python_version()}, warp-lang {wp.config.version}, numpy {np.__version__}",
        f"- command: `python scripts/check_exactness.py {' '.join(argv)}`",
        f"- batch: {', '.join(creatures)} × {', '.join(controllers)} (6 programs each), walk, {seconds:g} s",
        f"- tiled.SPLIT default: {SPLIT} (the table names each layout)",
        "",
        "| path | against | cases | fitness, height gain, failures bit for bit | work bit for bit "
        "| max Δ fitness [m] | max Δ height gain [m] | max Δ work [J] | max Δ work / work | failure flags equal |",
        "|---|---|---:|---|---|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        lines.append(f"| {r['a'][0]} ({r['a'][1]}) | {r['b'][0]} ({r['b'][1]}) | {r['cases']} | "
                     f"{'yes' if r['exact'] else 'no'} | {'yes' if r['exact_work'] else 'no'} | "
                     f"{r['fitness']:.2g} | {r['height_gain']:.2g} | "
                     f"{r['work']:.2g} | {r['work_rel']:.2g} | {'yes' if r['failed_equal'] else 'NO'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--device", default="cpu", help="cpu, or a CUDA device to compare against the CPU")
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--out", type=Path, help="results page to append a section to (created if missing)")
    ap.add_argument("--smoke", action="store_true", help="one creature and controller, 0.05 s; writes nothing")
    args = ap.parse_args(argv)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    wp.config.enable_cpu_blocks = True  # the tiled kernel on the CPU (tests run it the same way)
    wp.init()
    creatures, controllers = (CREATURES[:1], CONTROLLERS[:1]) if args.smoke else (CREATURES, CONTROLLERS)
    seconds = 0.05 if args.smoke else args.seconds
    if args.device.startswith("cuda"):
        pairs = [((p, args.device), ("fused", "cpu")) for p in CUDA_PATHS]
    else:
        pairs = [((a, "cpu"), (b, "cpu")) for a, b in CPU_PAIRS]
    rows = compare(pairs, creatures, controllers, seconds, 6)
    text = section(rows, args.device, seconds, argv, creatures, controllers)
    if args.out is not None and not args.smoke:
        append_section(args.out, "Which forward paths agree bit for bit", text)
    print(text)


if __name__ == "__main__":
    main()
