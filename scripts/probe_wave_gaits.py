"""How far do hand-designed travelling-wave gaits take a 3D chain creature (snake-3d)?

A diagnostic for the op-code benchmark: when evolved controllers fall short of a target on the snake, is
that the optimizer or the body? This script scores a grid of the classic limbless gaits written by hand as
periodic (CPG) controllers — lateral undulation (left and right rails in antiphase), vertical waves (top
rail) and their sums with a phase lag, which is sidewinding — over frequency, wave number per cell,
lateral-vertical lag and amplitudes, all in one batched evaluation of the walk task, and prints the best.

    python scripts/probe_wave_gaits.py                     # snake-3d, walk, CPU
    python scripts/probe_wave_gaits.py --top 20 --device cuda

Rails: the chain builder's 3D muscles come three per cell, (left, right, top), muscle 3k + r joining node
3k + r to node 3k + r + 3; the script checks that layout and stops with a one-line error otherwise.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time

import numpy as np

import crawlies
from crawlies.kernels.controllers import CpgProgram

FREQUENCIES = (0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)  # [Hz]; the CPG controller's default range is 0.5-3
PHASE_PER_CELL = tuple(np.pi / 5 * k for k in (-2.0, -1.0, -0.5, 0.5, 1.0, 2.0))  # [rad]; sign = direction
LAGS = tuple(np.pi / 2 * k for k in range(4))  # vertical wave's lag behind the lateral one [rad]
LATERAL_AMPLITUDES = (0.5, 1.0)
VERTICAL_AMPLITUDES = (0.0, 0.5, 1.0)


def chain_cells(spec) -> int:
    """Number of cells of a 3D chain creature; ``ValueError`` when the muscles are not its rails."""
    if spec.dims != 3 or len(spec.muscles) % 3 or spec.claws:
        raise ValueError(f"{spec.name}: expected a 3D chain creature (three rail muscles per cell, no claws)")
    for k, m in enumerate(spec.muscles):
        if (m.a, m.b) != (k, k + 3):
            raise ValueError(f"{spec.name}: muscle {k} joins nodes {m.a}-{m.b}, not the chain rail {k}-{k + 3}")
    return len(spec.muscles) // 3


def wave_gait(cells: int, frequency: float, phase_per_cell: float, lag: float, lateral: float,
              vertical: float) -> CpgProgram:
    """Left/right rails in antiphase carry the lateral wave; the top rail carries the vertical one."""
    amplitude, phase = [], []
    for k in range(cells):
        theta = phase_per_cell * k
        amplitude += [lateral, lateral, vertical]
        phase += [theta, theta + np.pi, theta + lag]
    n = 3 * cells
    return CpgProgram((frequency,) * n, tuple(amplitude), tuple(float(p) for p in phase), (0.0,) * n)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--creature", default="snake-3d", help="built-in name or file (default snake-3d)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    parser.add_argument("--seconds", type=float, default=10.0, help="evaluation length [s] (default 10)")
    parser.add_argument("--top", type=int, default=10, help="rows to print (default 10)")
    parser.add_argument("--frequencies", type=lambda v: tuple(float(x) for x in v.split(",")), default=FREQUENCIES,
                        help="comma-separated gait frequencies [Hz] (default %(default)s)")
    args = parser.parse_args(argv)
    try:
        spec = crawlies.load_creature(args.creature)
        cells = chain_cells(spec)
    except (KeyError, ValueError, OSError) as e:
        print(f"probe_wave_gaits: {e}", file=sys.stderr)
        return 2
    if not args.frequencies or min(args.frequencies) <= 0 or args.top < 1 or args.seconds <= 0:
        print("probe_wave_gaits: expected positive --frequencies, --seconds and --top", file=sys.stderr)
        return 2
    grid = list(itertools.product(args.frequencies, PHASE_PER_CELL, LAGS, LATERAL_AMPLITUDES, VERTICAL_AMPLITUDES))
    programs = [wave_gait(cells, *g) for g in grid]
    ev = crawlies.Evaluator(spec, crawlies.Task("walk"), device=args.device, seconds=args.seconds)
    t0 = time.perf_counter()
    score = ev.evaluate(programs)
    wall = time.perf_counter() - t0
    print(f"{spec.name}: {len(programs)} hand-designed wave gaits, walk {args.seconds:g} s, device {args.device}, "
          f"{wall:.1f} s")
    print("| frequency [Hz] | phase per cell [rad] | vertical lag [rad] | lateral | vertical | walk [m] "
          "| body lengths |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for i in np.argsort(-score.fitness, kind="stable")[: args.top]:
        f, phi, lag, lat, ver = grid[i]
        print(f"| {f:g} | {phi:+.3f} | {lag:.3f} | {lat:g} | {ver:g} | {score.fitness[i]:.3f} "
              f"| {score.body_lengths[i]:.2f} |")
    print(f"median walk {np.median(score.fitness):.3f} m, failed worlds {int(np.sum(score.failed))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
