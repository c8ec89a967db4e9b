"""Simulator throughput: spring-steps per second of the fused forward rollout, the simple per-step path
and the NumPy reference, measured side by side in one run.

    python scripts/bench_sim.py                      # CPU: populations 1, 64, 1024
    python scripts/bench_sim.py --device cuda        # adds 4k .. 256k on the GPU
    python scripts/bench_sim.py --smoke              # seconds-long sanity run (used by the tests)
    python scripts/bench_sim.py --out benchmarks/sim-cpu.md

A spring-step is one spring (bone or muscle) advanced by one time step. Every world is actuated by a
random periodic controller, so muscles work and feet touch the ground as in an evaluation.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import sys
import time

import numpy as np


def _controls(spec, count: int, seed: int):
    from crawlies.kernels.controllers import CpgConfig, CpgProgram

    rng = np.random.default_rng(seed)
    cfg = CpgConfig()
    return [CpgProgram.from_vector(rng.random(cfg.dimension(spec.channel_count)), spec.channel_count) for _ in
            range(count)]


def bench_warp(spec, count: int, steps: int, device: str, *, fused: bool, repeats: int = 1) -> float:
    """Best wall time [s] of ``steps`` steps for ``count`` worlds (compile and warm-up excluded)."""
    import warp as wp

    from crawlies.kernels.control import compile_control
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params
    from crawlies.kernels.rollout import new_state, rollout

    cm = compile_model([spec] * count, device)
    control = compile_control(cm, _controls(spec, count, 0), steps * 1e-3)
    params = sim_params(SimOptions())
    rollout(cm, control, params, 2, fused=fused)
    wp.synchronize_device(device)
    best = float("inf")
    for _ in range(repeats):
        state = new_state(cm)
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        rollout(cm, control, params, steps, fused=fused, state=state)
        wp.synchronize_device(device)
        best = min(best, time.perf_counter() - t0)
    return best


def bench_numpy(spec, count: int, steps: int) -> float:
    from crawlies.kernels.reference import ReferenceSim

    sim = ReferenceSim(spec, count)
    st = sim.initial_state()
    commands = np.random.default_rng(0).uniform(-1, 1, (count, spec.actuator_count))
    t0 = time.perf_counter()
    for _ in range(steps):
        st = sim.step(st, commands)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    parser.add_argument("--creature", default="quadruped-3d", help="built-in name or file (default: quadruped-3d)")
    parser.add_argument("--populations", default=None, help="comma-separated world counts")
    parser.add_argument("--steps", type=int, default=1000, help="steps per rollout (default: 1000 = 1 s)")
    parser.add_argument("--no-numpy", action="store_true", help="skip the NumPy reference")
    parser.add_argument("--no-per-step", action="store_true", help="skip the one-launch-per-step path")
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, for tests")
    parser.add_argument("--out", default=None, help="append a Markdown table to this file")
    args = parser.parse_args(argv)

    from crawlies.creatures.format import load_creature
    from crawlies.kernels.simulate import resolve_device

    device = resolve_device("cuda" if args.device == "cuda" else args.device)
    spec = load_creature(args.creature)
    if args.populations:
        pops = [int(p) for p in args.populations.split(",")]
    elif args.smoke:
        pops = [1, 8]
    elif device.startswith("cuda"):
        pops = [1024, 4096, 16384, 65536, 262144]
    else:
        pops = [1, 64, 1024]
    steps = 50 if args.smoke else args.steps
    springs = spec.spring_count
    rows = []
    for n in pops:
        fused = bench_warp(spec, n, steps, device, fused=True, repeats=1 if args.smoke else 2)
        per_step = None if args.no_per_step else bench_warp(spec, n, steps, device, fused=False)
        ref = None if (args.no_numpy or n > 4096) else bench_numpy(spec, n, max(steps // 10, 5))
        rate = lambda t, k=steps, n=n: n * k * springs / t  # noqa: E731
        row = {
            "population": n,
            "fused": rate(fused),
            "per_step": rate(per_step) if per_step else None,
            "numpy": rate(ref, max(steps // 10, 5)) if ref else None,
            "world_s_per_s": n * steps * 1e-3 / fused,
        }
        rows.append(row)
        print(
            f"{n:>8} worlds  fused {row['fused'] / 1e6:9.1f} M  per-step "
            + (f"{row['per_step'] / 1e6:9.1f} M" if per_step else "        -  ")
            + "  numpy "
            + (f"{row['numpy'] / 1e6:7.2f} M" if ref else "      -  ")
            + f"  spring-steps/s   ({row['world_s_per_s']:.1f} world-s/s)",
            flush=True,
        )
    if args.out:
        _write(args, rows, spec, device, steps)
    return 0


def _write(args, rows, spec, device, steps) -> None:
    import warp as wp

    name = wp.get_device(device).name if device.startswith("cuda") else platform.processor() or platform.machine()
    fmt = lambda v: "-" if v is None else f"{v / 1e6:,.1f}"  # noqa: E731
    lines = [
        f"\n## {spec.name} ({spec.node_count} nodes, {spec.spring_count} springs) on {device} ({name})\n",
        f"- date: {datetime.date.today().isoformat()}; warp {wp.config.version}; python {platform.python_version()}",
        f"- command: `python scripts/bench_sim.py {' '.join(sys.argv[1:])}`",
        f"- {steps} steps per rollout, random CPG actuation; M spring-steps/s (higher is better)\n",
        "| population | fused | per-step launches | NumPy reference | fused / per-step | fused / NumPy "
        "| world-s per s |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        ratio_ps = f"{r['fused'] / r['per_step']:.1f}×" if r["per_step"] else "-"
        ratio_np = f"{r['fused'] / r['numpy']:.1f}×" if r["numpy"] else "-"
        lines.append(f"| {r['population']:,} | {fmt(r['fused'])} | {fmt(r['per_step'])} | {fmt(r['numpy'])} | "
                     f"{ratio_ps} | {ratio_np} | {r['world_s_per_s']:,.0f} |")
    with open(args.out, "a") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
