"""Ray on this machine: compare throughput with 1 and 2 Ray workers, Ray's overhead against the local
compare, and island-model evolve on Ray actors against in-process islands.

    python scripts/bench_ray.py                            # measure, print the Markdown block
    python scripts/bench_ray.py --out benchmarks/ray.md    # and rewrite the block between its markers
    python scripts/bench_ray.py --smoke                    # seconds-long sanity run (used by the tests)

Each Ray configuration gets a fresh local cluster (``ray.init(address="local", num_cpus=W)``, not timed)
and one compare on a cold cluster (new worker processes import crawlies and Warp, as every new
``crawlies compare --ray`` job does) followed by one on the same, warm cluster (as from a long-lived
Python session). Ray runs use one CPU per task, so "W workers" means W runs at once.
The targets: ≥ 1.7× the throughput with 2 workers than with 1; ≤ 10 % more wall time than local.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import logging
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # local clusters on loopback
# One BLAS thread per process everywhere, as Ray gives its one-CPU workers: on 2 shared cores, NumPy's
# default of one BLAS thread per core made CMA-ES runs in the driver up to 2x slower, which is not Ray's doing.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

BEGIN, END = "<!-- bench_ray: begin -->", "<!-- bench_ray: end -->"
#: The "small compare": 2 optimizers × 4 seeds on a 2D quadruped, 400 rollouts of 5 s each per run.
COMPARE = {"optimizers": ("ga", "cmaes"), "creatures": ("quadruped-2d",), "tasks": ("walk",), "seeds": (0, 1, 2, 3),
           "budget": 400, "seconds": 5.0, "checkpoints": 5, "device": "cpu", "video": False}
SMOKE_COMPARE = {**COMPARE, "optimizers": ("ga",), "seeds": (0, 1), "budget": 16, "seconds": 0.25, "checkpoints": 2,
                 "sections": {"ga": {"population": 8}}}
ISLANDS = {"population": 64, "generations": 8, "seconds": 5.0, "device": "cpu", "seed": 0, "islands": 2,
           "migration_interval": 2, "migrants": 2}
SMOKE_ISLANDS = {**ISLANDS, "population": 6, "generations": 1, "seconds": 0.25}


def _results_without_wall(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv", newline="") as fh:
        return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in csv.DictReader(fh)]


def _best(run_dir: Path) -> dict:
    return json.loads((run_dir / "best.json").read_text())


def _timed_compare(out: Path, config: dict, **kwargs) -> tuple[float, int]:
    """(wall seconds, rollouts) of one compare into a fresh directory."""
    from crawlies.optim.compare import compare

    start = time.perf_counter()
    result = compare(out=out, **config, **kwargs)
    wall = time.perf_counter() - start
    if result.ran != len(result.runs) or any(doc["status"] != "ok" for doc in result.runs):
        raise RuntimeError(f"bench: a run failed or was skipped in {out}")
    return wall, sum(int(doc["rollouts"]) for doc in result.runs)


def _start_ray(workers: int):
    import ray

    if ray.is_initialized():
        ray.shutdown()
    ray.init(address="local", num_cpus=workers, include_dashboard=False, object_store_memory=100 * 1024**2,
             logging_level=logging.WARNING, log_to_driver=False)
    return ray


def _timed_islands(out: Path, islands: dict, ray: bool | None) -> tuple[float, int]:
    import crawlies

    start = time.perf_counter()
    result = crawlies.evolve("quadruped-2d", out=out, ray=ray, **islands)
    return time.perf_counter() - start, result.rollouts


def measure(scratch: Path, *, repeats: int, config: dict, islands: dict, smoke: bool) -> dict:
    """Wall times of every configuration in each of ``repeats`` repetitions (the order reversed every other
    repetition, against drift in the machine's load); checks Ray's results equal the local ones.

    ``smoke``: only the local compare, Ray on the cluster this process is connected to (else a new local
    one), and the islands both ways.
    """
    from crawlies.distributed import connect, ray_executor

    walls: dict[str, list[float]] = {}
    counts: dict[str, int] = {}

    def record(name: str, timed: tuple[float, int]) -> None:
        walls.setdefault(name, []).append(timed[0])
        counts[name] = timed[1]
        print(f"{name}: {timed[0]:.2f} s, {timed[1]} rollouts (load {os.getloadavg()[0]:.1f})", file=sys.stderr,
              flush=True)

    def local(r: int, workers: int) -> None:
        name = "local, serial" if workers == 1 else "local, 2 processes"
        record(name, _timed_compare(scratch / f"local{workers}-{r}", config, workers=workers))

    def on_ray(r: int, workers: int) -> None:
        ray = connect("local") if smoke else _start_ray(workers)
        for phase in ("cold",) if smoke else ("cold", "warm"):
            out = scratch / f"ray{workers}-{phase}-{r}"
            record(f"Ray, {workers} worker{'s' * (workers > 1)}, {phase}",
                   _timed_compare(out, config, executor=ray_executor()))
            if _results_without_wall(out) != _results_without_wall(scratch / f"local1-{r}"):
                raise RuntimeError(f"bench: Ray's results.csv differs from the local one ({out})")
        if workers == 2:  # islands right after, on the same (warm) cluster, and in this process
            record("islands on 2 Ray actors", _timed_islands(scratch / f"isl-ray-{r}", islands, True))
            record("islands in one process", _timed_islands(scratch / f"isl-local-{r}", islands, None))
            if _best(scratch / f"isl-ray-{r}") != _best(scratch / f"isl-local-{r}"):
                raise RuntimeError("bench: the islands' best.json on Ray differs from the in-process one")
        if not smoke:
            ray.shutdown()

    steps = [(local, 1), (on_ray, 2)] if smoke else [(local, 1), (local, 2), (on_ray, 1), (on_ray, 2)]
    _timed_compare(scratch / "warm-up", {**config, "budget": min(config["budget"], 80), "seeds": config["seeds"][:1]})
    for r in range(repeats):  # (the warm-up compiled any Warp kernel not in the cache yet)
        order = steps if r % 2 == 0 or smoke else [steps[0], *reversed(steps[1:])]  # local serial first: reference
        for step, workers in order:
            step(r, workers)
    return {"walls": walls, "counts": counts}


def _ratio(walls: dict[str, list[float]], slow: str, fast: str) -> str:
    """Median (and range) over repetitions of wall(slow) / wall(fast), paired within each repetition."""
    ratios = [a / b for a, b in zip(walls[slow], walls[fast], strict=True)]
    return f"**{statistics.median(ratios):.2f}×** ({min(ratios):.2f}–{max(ratios):.2f})"


def _overhead(walls: dict[str, list[float]], ray: str, local: str) -> str:
    extra = [a / b - 1 for a, b in zip(walls[ray], walls[local], strict=True)]
    return f"**{statistics.median(extra):+.0%}** ({min(extra):+.0%} to {max(extra):+.0%})"


def report(measured: dict, *, repeats: int, config: dict, islands: dict, command: str, load: float,
           smoke: bool = False) -> str:
    walls, counts = measured["walls"], measured["counts"]
    rollouts = counts["local, serial"]
    lines = [
        BEGIN,
        f"- date: {datetime.datetime.now().isoformat(timespec='minutes')}",
        f"- command: `{command}`",
        f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}; load average before the run: {load:.2f} (other processes share these cores)",
        f"- compare: {', '.join(config['optimizers'])} × {', '.join(config['creatures'])} × seeds "
        f"{', '.join(map(str, config['seeds']))}: {len(config['optimizers']) * len(config['seeds'])} runs of "
        f"{config['budget']} rollouts of {config['seconds']} s ({rollouts} rollouts); {repeats} repetition(s); "
        "every Ray results.csv equalled the local one (but wall time)",
        "",
        "| compare | wall [s], median (range) | rollouts/s (median) |",
        "|---|---|---|",
    ]
    for name, values in walls.items():
        if not name.startswith("islands"):
            w = statistics.median(values)
            lines.append(f"| {name} | {w:.1f} ({min(values):.1f}–{max(values):.1f}) | {rollouts / w:.0f} |")
    if "Ray, 1 worker, cold" in walls:
        lines += [
            "",
            "Per repetition (paired), median and range:",
            "",
            f"- throughput, 2 Ray workers vs 1: {_ratio(walls, 'Ray, 1 worker, warm', 'Ray, 2 workers, warm')} warm, "
            f"{_ratio(walls, 'Ray, 1 worker, cold', 'Ray, 2 workers, cold')} cold (target ≥ 1.7×)",
            "- Ray's overhead, 2 workers vs the local compare with 2 processes (the same parallelism): "
            f"{_overhead(walls, 'Ray, 2 workers, cold', 'local, 2 processes')} cold, "
            f"{_overhead(walls, 'Ray, 2 workers, warm', 'local, 2 processes')} warm (target ≤ +10 %)",
            "- vs the default local compare (one run after the other, batches sharded over both cores): "
            f"{_overhead(walls, 'Ray, 2 workers, cold', 'local, serial')} cold, "
            f"{_overhead(walls, 'Ray, 2 workers, warm', 'local, serial')} warm",
        ]
    isl = counts["islands in one process"]
    lines += [
        "",
        f"Island evolve: {islands['islands']} islands × {islands['population']} individuals × "
        f"{islands['generations']} generations of {islands['seconds']} s on quadruped-2d ({isl} rollouts; the same "
        "best.json both ways); Ray: one actor per island, on the 2-CPU cluster the compare had just used:",
        "",
        "| islands | wall [s], median (range) | rollouts/s (median) |",
        "|---|---|---|",
    ]
    for name in ("islands in one process", "islands on 2 Ray actors"):
        values = walls[name]
        w = statistics.median(values)
        lines.append(f"| {name} | {w:.1f} ({min(values):.1f}–{max(values):.1f}) | {isl / w:.0f} |")
    lines.append(END)
    return "\n".join(lines)


def write_block(path: Path, block: str) -> None:
    """Replace the block between the markers in ``path`` (or create the file holding just the block)."""
    text = path.read_text() if path.exists() else block + "\n"
    if BEGIN in text and END in text:
        text = text[: text.index(BEGIN)] + block + text[text.index(END) + len(END):]
    path.write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="repetitions of every measurement (default 5)")
    parser.add_argument("--smoke", action="store_true", help="tiny compare and islands, once (for tests)")
    parser.add_argument("--out", help="Markdown file whose bench_ray block to rewrite")
    args = parser.parse_args(argv)
    config, islands = (SMOKE_COMPARE, SMOKE_ISLANDS) if args.smoke else (COMPARE, ISLANDS)
    repeats = 1 if args.smoke else args.repeats
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_ray-") as scratch:
        measured = measure(Path(scratch), repeats=repeats, config=config, islands=islands, smoke=args.smoke)
    command = "python scripts/bench_ray.py" + (" --smoke" if args.smoke else "") + (
        f" --repeats {args.repeats}" if args.repeats != 5 and not args.smoke else "")
    block = report(measured, repeats=repeats, config=config, islands=islands, command=command, load=load,
                   smoke=args.smoke)
    print(block)
    if args.out:
        write_block(Path(args.out), block)
    return 0


if __name__ == "__main__":
    sys.exit(main())
