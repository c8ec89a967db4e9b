"""What encoding one checkpoint costs as a run's trace grows: the whole payload encoded at once (the trace
inside it) against the run writer's way (each trace entry encoded once, when it first goes into a
checkpoint, and spliced in: ``crawlies.runs.checkpoint_text(..., trace_json=...)``), for a 256-genome
op-code population.

    python scripts/bench_checkpoint.py [--generations 200,2000] [--population 256] [--repeats 7]

Both give the same text (checked); the figure is the best of ``--repeats`` of encoding one checkpoint whose
last trace entry is the only one not encoded yet. Writing the file and its fsync are not included.
"""

from __future__ import annotations

import argparse
import sys
import time


def time_checkpoint(generations: int, population: int, repeats: int) -> tuple[int, float, float]:
    """(checkpoint size [bytes], best seconds encoded whole, best seconds with the trace spliced)."""
    import numpy as np

    from crawlies.kernels.controllers import OpcodeProgram
    from crawlies.optim.base import IterationRecord, RunCheckpoint
    from crawlies.runs import canonical_json, checkpoint_text

    rng = np.random.default_rng(0)
    optimizer = {"population": [OpcodeProgram.random(rng, 12, 4).to_dict() for _ in range(population)],
                 "fitness": rng.normal(size=population).tolist()}
    metrics = dict(zip(("fitness", "displacement", "body_lengths", "height_gain", "work"),
                       rng.normal(size=5).tolist(), strict=True))
    trace = tuple(IterationRecord(i, float(i), 0.5, 0.5, 0.1, population * (i + 1), 0.05 * i, dict(metrics))
                  for i in range(generations))
    checkpoint = RunCheckpoint(trace, population * generations, 0.05 * generations, metrics, optimizer)
    head = {"config_digest": "-", "generation": generations - 1}
    encoded = [canonical_json(r.to_dict()) for r in trace[:-1]]

    def whole() -> str:
        return checkpoint_text({**head, "run": checkpoint.to_dict()})

    def spliced() -> str:
        entries = [*encoded, canonical_json(trace[-1].to_dict())]
        return checkpoint_text({**head, "run": checkpoint.to_dict(trace=False)}, entries)

    text = whole()
    if spliced() != text:
        raise AssertionError("the two encodings differ")
    times = []
    for fn in (whole, spliced):
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        times.append(best)
    return len(text.encode()), times[0], times[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--generations", default="200,2000", help="trace lengths to time")
    parser.add_argument("--population", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    for n in (int(g) for g in args.generations.split(",")):
        size, whole, spliced = time_checkpoint(n, args.population, args.repeats)
        print(f"{n:6d} generations, {args.population} genomes: checkpoint {size / 1e3:6.0f} kB, encoded "
              f"{whole * 1e3:7.1f} ms whole, {spliced * 1e3:6.1f} ms with the trace spliced", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
