"""What the stable-step estimate costs as a creature grows: the dense eigensolve against the O(elements) bound.

    python scripts/bench_stability.py [--cells 50,150,300,600] [--dense-up-to 1300] [--repeats 3]

Each creature is a bar of ``cells`` cubes (4 (cells + 1) nodes of 0.1 kg, 13 bones and 2 muscles per cell),
so the element count grows with the node count as in a real body. Per size: the best of ``--repeats`` of
:func:`crawlies.step_stability` as it runs (a dense eigensolve up to ``DENSE_DOFS`` coordinates, the bound
beyond), and of the same estimate with the dense eigensolve forced (only up to ``--dense-up-to`` nodes: it
grows with the cube of the node count), and how far apart their largest stable steps are.
"""

from __future__ import annotations

import argparse
import time


def bar(cells: int):
    """A bar of ``cells`` cubes of 0.1 m along +x, diagonally braced, with two muscles under each cube."""
    from crawlies.creatures.builder import CreatureBuilder

    b = CreatureBuilder(3, f"bar-{cells}")
    for i in range(cells + 1):
        for y in (0.05, 0.15):
            for z in (-0.05, 0.05):
                b.node((0.1 * i, y, z), mass=0.1)

    def at(i: int, top: int, side: int) -> int:
        return 4 * i + 2 * top + side

    for i in range(cells + 1):
        for u, v in (((0, 0), (0, 1)), ((1, 0), (1, 1)), ((0, 0), (1, 0)), ((0, 1), (1, 1)), ((0, 0), (1, 1))):
            b.bone(at(i, *u), at(i, *v))
        if i == cells:
            continue
        for top in (0, 1):
            for side in (0, 1):
                b.bone(at(i, top, side), at(i + 1, top, side))
        b.bone(at(i, 1, 0), at(i + 1, 1, 1))
        b.bone(at(i, 1, 1), at(i + 1, 1, 0))
        b.muscle(at(i, 0, 0), at(i + 1, 0, 1))
        b.muscle(at(i, 0, 1), at(i + 1, 0, 0))
    return b.build()


def best_of(repeats: int, fn):
    """(best seconds, last result) of ``repeats`` calls."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", default="50,150,300,600", help="comma-separated bar lengths in cubes")
    ap.add_argument("--dense-up-to", type=int, default=1300, help="time the forced dense path up to this many nodes")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)

    from unittest import mock

    import crawlies.kernels.stability as stability

    for cells in (int(c) for c in args.cells.split(",")):
        spec = bar(cells)
        springs = len(spec.bones) + len(spec.muscles)
        dofs = spec.node_count * spec.dims
        path = "dense" if dofs <= stability.DENSE_DOFS else "bound"
        t_auto, auto = best_of(args.repeats, lambda spec=spec: stability.step_stability(spec))
        line = (f"{spec.node_count:6d} nodes {springs:6d} springs: as run ({path}) {t_auto:7.3f} s, "
                f"max_dt {auto.max_dt:.9g} s")
        if spec.node_count <= args.dense_up_to:
            with mock.patch.object(stability, "DENSE_DOFS", dofs):
                t_dense, dense = best_of(args.repeats, lambda spec=spec: stability.step_stability(spec))
            rel = abs(auto.max_dt - dense.max_dt) / dense.max_dt
            line += f"; dense {t_dense:7.3f} s, max_dt {dense.max_dt:.9g} s (relative difference {rel:.1e})"
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
