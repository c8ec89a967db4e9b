"""What one checkpoint costs as a run's trace grows, for a 256-genome op-code population: a format-1
checkpoint (the whole trace inside it, encoded at once) against format 2 (the trace in ``trace.jsonl``, one
line appended per generation; the checkpoint holds only the line count and their SHA-256).

    python scripts/bench_checkpoint.py [--generations 200,2000] [--population 256] [--repeats 7]

Per trace length: each checkpoint's size and the best of ``--repeats`` of encoding it (format 2: also what
each generation adds, encoding its trace line and updating the running SHA-256). Writing the files and
their fsyncs are not included.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time


def time_checkpoint(generations: int, population: int, repeats: int) -> dict[str, float]:
    """Sizes [bytes] and best seconds of both formats' checkpoints after ``generations`` generations."""
    import numpy as np

    from crawlies.optim.base import IterationRecord, RunCheckpoint
    from crawlies.optim.genomes import OpcodeProgram
    from crawlies.runs import checkpoint_text, trace_line, trace_text

    rng = np.random.default_rng(0)
    optimizer = {"population": [OpcodeProgram.random(rng, 12, 4).to_dict() for _ in range(population)],
                 "fitness": rng.normal(size=population).tolist()}
    metrics = dict(zip(("fitness", "displacement", "body_lengths", "height_gain", "work"),
                       rng.normal(size=5).tolist(), strict=True))
    trace = tuple(IterationRecord(i, float(i), 0.5, 0.5, 0.1, population * (i + 1), 0.05 * i, dict(metrics))
                  for i in range(generations))
    checkpoint = RunCheckpoint(trace, population * generations, 0.05 * generations, metrics, optimizer)
    head = {"config_digest": "-", "generation": generations - 1}
    running = hashlib.sha256(trace_text([trace_line(r) for r in trace[:-1]]).encode())

    def version_1() -> str:
        return checkpoint_text({**head, "run": checkpoint.to_dict()}, format_version=1)

    def per_generation():
        digest = running.copy()
        digest.update(trace_text([trace_line(trace[-1])]).encode())
        return digest

    def version_2() -> str:
        counted = {"trace_count": generations, "trace_sha256": per_generation().hexdigest()}
        return checkpoint_text({**head, "run": checkpoint.to_dict(trace=False) | counted})

    def best(fn) -> float:
        out = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            out = min(out, time.perf_counter() - t0)
        return out

    return {"bytes_1": len(version_1().encode()), "bytes_2": len(version_2().encode()),
            "seconds_1": best(version_1), "seconds_2": best(version_2), "line_seconds": best(per_generation)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--generations", default="200,2000", help="trace lengths to time")
    parser.add_argument("--population", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    for n in (int(g) for g in args.generations.split(",")):
        t = time_checkpoint(n, args.population, args.repeats)
        print(f"{n:6d} generations, {args.population} genomes: format 1 {t['bytes_1'] / 1e3:6.0f} kB encoded in "
              f"{t['seconds_1'] * 1e3:6.1f} ms; format 2 {t['bytes_2'] / 1e3:6.0f} kB in "
              f"{t['seconds_2'] * 1e3:5.1f} ms (+ {t['line_seconds'] * 1e6:.0f} us per generation for its trace line)",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
