"""Run every CUDA kernel path once on small batches, for NVIDIA's compute-sanitizer to check.

    compute-sanitizer --tool memcheck python scripts/sanitize_cuda.py
    compute-sanitizer --tool racecheck python scripts/sanitize_cuda.py --quick
    compute-sanitizer --tool synccheck python scripts/sanitize_cuda.py --quick

Paths: the tiled kernel in both layouts (split and gather), with and without angular springs; the unrolled
kernel; the fused and per-step kernels; the differentiable rollout and its gradient; op-code, tree and CPG
controllers. Batch sizes are ragged (not a multiple of the worlds a block holds) so that the guards on a
block's last, partly empty, worlds run. Each check compares the path's fitness with the fused kernel's and
with its own second run, so a path that reads the wrong memory without faulting, or races in global memory
(which racecheck, a shared-memory checker, does not see), is caught too. Prints one line per check and exits 1
when one differs (the sanitizer reports its own findings and sets its own exit code with --error-exitcode).
``--device cpu`` checks the paths the CPU has (unrolled, per-step, gradient) against the fused kernel.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def _angular_creature():
    """A 3D creature with an actuated angular spring and a claw: the tiled kernel's angular variant."""
    from crawlies.creatures.builder import CreatureBuilder
    from crawlies.creatures.library import builtin_creature

    base = builtin_creature("crab-3d")
    b = CreatureBuilder(dims=3, name="crab-3d-angular")
    for n in base.nodes:
        b.node(n.position, mass=n.mass, radius=n.radius, friction=n.friction)
    for bone in base.bones:
        b.bone(bone.a, bone.b)
    for m in base.muscles:
        b.muscle(m.a, m.b, m.stiffness, m.damping, min_ratio=m.min_ratio, max_ratio=m.max_ratio)
    for c in base.claws:
        b.claw(c.node, c.strength)
    # A knee: the first node with two bone neighbours that are not bone-linked to each other.
    neighbours: dict[int, set[int]] = {}
    for bone in base.bones:
        neighbours.setdefault(bone.a, set()).add(bone.b)
        neighbours.setdefault(bone.b, set()).add(bone.a)
    j, i, k = next((j, i, k) for j, ns in sorted(neighbours.items()) for i in sorted(ns) for k in sorted(ns)
                   if i < k and k not in neighbours[i])
    b.angular_spring(i, j, k, actuated=True)
    return b.build()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=0.05, help="simulated time per rollout [s]")
    parser.add_argument("--quick", action="store_true", help="one creature and batch size (racecheck is slow)")
    parser.add_argument("--device", default="cuda:0")
    args = parser.parse_args(argv)

    import warp as wp

    wp.config.quiet = True
    wp.init()
    gpu = args.device.startswith("cuda")
    if gpu and not wp.is_cuda_available():
        print("sanitize_cuda: error: no CUDA device (--device cpu checks the CPU paths)", file=sys.stderr)
        return 2
    from crawlies.creatures.library import builtin_creature
    from crawlies.kernels.backends import tiled
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.gradient.simulator import DiffSimulator
    from crawlies.kernels.tasks import Task
    from crawlies.optim.problem import ControllerProblem

    creatures = [builtin_creature("quadruped-3d")]
    if not args.quick:
        creatures += [builtin_creature("crab-3d"), builtin_creature("worm-2d"), _angular_creature()]
    batches = (5,) if args.quick else (5, 37)
    task = Task("walk")
    failures = 0
    for spec in creatures:
        for controller in ("opcodes", "trees", "cpg"):
            reference = Evaluator(spec, task, seconds=args.seconds, device=args.device, path="fused")
            problem = ControllerProblem(reference, controller)
            for count in batches:
                rng = np.random.default_rng(count)
                programs = [problem.decode(problem.random_genome(rng)) for _ in range(count)]
                want = reference.evaluate(programs).fitness
                runs = [("tiled split", "tiled", True), ("tiled gather", "tiled", False)] if gpu else []
                runs += [("unrolled", "unrolled", None), ("per-step", "per-step", None)]
                for label, path, split in runs:
                    tiled.SPLIT = split
                    try:
                        ev = Evaluator(spec, task, seconds=args.seconds, device=args.device, path=path)
                        got, again = ev.evaluate(programs).fitness, ev.evaluate(programs).fitness
                    finally:
                        tiled.SPLIT = None
                    ok = np.allclose(got, want, rtol=1e-4, atol=1e-5)
                    same = np.array_equal(got, again)
                    failures += not (ok and same)
                    verdict = ("ok" if ok else "DIFFERS") + ("" if same else " NOT-REPEATABLE")
                    print(f"{spec.name:16s} {controller:8s} {count:3d} worlds {label:13s} {verdict} "
                          f"(max |diff| {np.max(np.abs(got - want)):.2e} m, repeat {np.max(np.abs(got - again)):.2e})",
                          flush=True)
            if controller == "cpg":
                sim = DiffSimulator(spec, task, seconds=args.seconds, device=args.device)
                programs = [problem.decode(problem.random_genome(np.random.default_rng(1))) for _ in range(3)]
                grads = sim.gradient(programs).gradients
                finite = all(np.isfinite(g).all() for g in grads)
                failures += not finite
                print(f"{spec.name:16s} {controller:8s}   3 worlds gradient      {'ok' if finite else 'NOT FINITE'}",
                      flush=True)
    print(f"sanitize_cuda: {failures} check(s) differ" if failures else "sanitize_cuda: every path agrees")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
