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
import itertools
import platform
import sys
import time

import numpy as np


def _controls(spec, count: int, seed: int):
    from crawlies.kernels.controllers import CpgConfig, CpgProgram

    rng = np.random.default_rng(seed)
    cfg = CpgConfig()
    return [
        CpgProgram.from_vector(rng.random(cfg.dimension(spec.channel_count)), spec.channel_count) for _ in range(count)
    ]


def bench_warp(spec, count: int, steps: int, device: str, *, path: str, repeats: int = 1, block_dim: int = 64) -> float:
    """Best wall time [s] of ``steps`` steps for ``count`` worlds (compile and warm-up excluded).

    ``path``: ``fused`` (one thread per world), ``per-step`` (one launch per step) or ``tiled``
    (one block per world; CUDA).
    """
    import warp as wp

    from crawlies.kernels.control import compile_control
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params
    from crawlies.kernels.rollout import new_state, rollout
    from crawlies.kernels.tiled import build_incidence, rollout_tiled

    cm = compile_model([spec] * count, device)
    control = compile_control(cm, _controls(spec, count, 0), steps * 1e-3)
    params = sim_params(SimOptions())
    tm = build_incidence(cm, block_dim=block_dim) if path == "tiled" else None

    def run(n_steps):
        state = new_state(cm)
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        if tm is not None:
            rollout_tiled(tm, control, params, state, n_steps)
        else:
            rollout(cm, control, params, n_steps, fused=path == "fused", state=state)
        wp.synchronize_device(device)
        return time.perf_counter() - t0

    run(2)
    return min(run(steps) for _ in range(repeats))


def bench_generation(spec, population: int, device: str, seconds: float = 10.0) -> float:
    """Wall time [s] of one GA generation's evaluation: ``population`` op-code genomes × ``seconds``."""
    from crawlies.kernels.controllers import OpcodeProgram
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.tasks import Task

    rng = np.random.default_rng(0)
    progs = [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(population)]
    ev = Evaluator(spec, Task("walk"), seconds=seconds, device=device)
    ev.evaluate(progs[:2])
    ev.evaluate(progs)
    return ev.last.seconds


def bench_numpy(spec, count: int, steps: int) -> float:
    from crawlies.kernels.reference import ReferenceSim

    sim = ReferenceSim(spec, count)
    st = sim.initial_state()
    commands = np.random.default_rng(0).uniform(-1, 1, (count, spec.actuator_count))
    t0 = time.perf_counter()
    for _ in range(steps):
        st = sim.step(st, commands)
    return time.perf_counter() - t0


def bench_sharded(spec, count: int, steps: int, threads: int) -> float:
    """CPU: the fused kernel over ``threads`` shards launched from as many Python threads."""
    from concurrent.futures import ThreadPoolExecutor

    import warp as wp

    from crawlies.kernels.control import compile_control
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params
    from crawlies.kernels.rollout import rollout

    bounds = np.linspace(0, count, threads + 1).round().astype(int)
    params = sim_params(SimOptions())
    shards = []
    for a, b in itertools.pairwise(bounds):
        cm = compile_model([spec] * int(b - a), "cpu")
        shards.append((cm, compile_control(cm, _controls(spec, int(b - a), int(a)), steps * 1e-3)))
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(lambda sc: rollout(sc[0], sc[1], params, 2), shards))
        t0 = time.perf_counter()
        list(pool.map(lambda sc: rollout(sc[0], sc[1], params, steps), shards))
        wp.synchronize_device("cpu")
        return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    parser.add_argument("--creature", default="quadruped-3d", help="built-in name or file (default: quadruped-3d)")
    parser.add_argument("--populations", default=None, help="comma-separated world counts")
    parser.add_argument("--steps", type=int, default=1000, help="steps per rollout (default: 1000 = 1 s)")
    parser.add_argument(
        "--generation",
        type=int,
        default=None,
        help="also time one GA generation of this many genomes x 10 s (default: 256 CPU, 4096 GPU)",
    )
    parser.add_argument("--block-dim", type=int, default=64, help="tiled path: threads per block (default 64)")
    parser.add_argument("--no-fused", action="store_true", help="GPU: skip the thread-per-world fused path")
    parser.add_argument("--no-numpy", action="store_true", help="skip the NumPy reference")
    parser.add_argument("--no-per-step", action="store_true", help="skip the one-launch-per-step path")
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, for tests")
    parser.add_argument("--out", default=None, help="append a Markdown table to this file")
    args = parser.parse_args(argv)

    from crawlies.creatures.format import load_creature
    from crawlies.kernels.simulate import resolve_device

    device = resolve_device("cuda" if args.device == "cuda" else args.device)
    gpu = device.startswith("cuda")
    spec = load_creature(args.creature)
    if args.populations:
        pops = [int(p) for p in args.populations.split(",")]
    elif args.smoke:
        pops = [1, 8]
    elif gpu:
        pops = [1024, 4096, 16384, 65536, 262144]
    else:
        pops = [1, 64, 1024]
    steps = 50 if args.smoke else args.steps
    springs = spec.spring_count
    rows = []
    for n in pops:
        rate = lambda t, k=steps, n=n: None if t is None else n * k * springs / t  # noqa: E731
        main_path = "tiled" if gpu else "fused"
        t_main = bench_warp(
            spec, n, steps, device, path=main_path, repeats=1 if args.smoke else 2, block_dim=args.block_dim
        )
        t_fused = bench_warp(spec, n, steps, device, path="fused") if gpu and not args.no_fused else None
        t_step = None
        if not args.no_per_step and not (gpu is False and n > 1024 and not args.smoke):
            t_step = bench_warp(spec, n, min(steps, 200) if n >= 65536 else steps, device, path="per-step")
            t_step = t_step * steps / (min(steps, 200) if n >= 65536 else steps)
        t_two = bench_sharded(spec, n, steps, 2) if (not gpu and n >= 2) else None
        ref_steps = max(steps // 10, 5)
        t_ref = None if (args.no_numpy or n > 4096) else bench_numpy(spec, n, ref_steps)
        row = {
            "population": n,
            "main": rate(t_main),
            "fused": rate(t_fused),
            "per_step": rate(t_step),
            "two_threads": rate(t_two),
            "numpy": None if t_ref is None else n * ref_steps * springs / t_ref,
            "world_s_per_s": n * steps * 1e-3 / t_main,
            "path": main_path,
        }
        rows.append(row)
        print(
            f"{n:>8} worlds  "
            + "  ".join(
                f"{k} {row[k] / 1e6:9.1f} M"
                for k in ("main", "fused", "per_step", "two_threads", "numpy")
                if row[k] is not None
            )
            + f"  spring-steps/s  ({row['world_s_per_s']:.1f} world-s/s, main = {main_path})",
            flush=True,
        )
    gen = None
    if not args.smoke:
        population = args.generation or (4096 if gpu else 256)
        gen = (population, bench_generation(spec, population, device))
        print(f"GA generation: {population} x {spec.name} x 10 s evaluated in {gen[1]:.3f} s", flush=True)
    if args.out:
        _write(args, rows, spec, device, steps, gen)
    return 0


def _write(args, rows, spec, device, steps, gen) -> None:
    import warp as wp

    name = wp.get_device(device).name if device.startswith("cuda") else platform.processor() or platform.machine()
    fmt = lambda v: "-" if v is None else f"{v / 1e6:,.1f}"  # noqa: E731
    lines = [
        f"\n## {spec.name} ({spec.node_count} nodes, {spec.spring_count} springs) on {device} ({name})\n",
        f"- date: {datetime.date.today().isoformat()}; warp {wp.config.version}; python {platform.python_version()}",
        f"- command: `python scripts/bench_sim.py {' '.join(sys.argv[1:])}`",
        f"- {steps} steps per rollout, random CPG actuation; M spring-steps/s (higher is better); "
        f"main path = {rows[0]['path']}"
        + (f" (block_dim {args.block_dim})" if rows[0]["path"] == "tiled" else "")
        + "\n",
        "| population | main path | fused (thread/world) | per-step launches | 2 CPU threads | NumPy reference "
        "| main / per-step | main / NumPy | world-s per s |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        ratio = lambda a, b, r=r: f"{r[a] / r[b]:.1f}×" if r[a] and r[b] else "-"  # noqa: E731
        lines.append(
            f"| {r['population']:,} | {fmt(r['main'])} | {fmt(r['fused'])} | {fmt(r['per_step'])} | "
            f"{fmt(r['two_threads'])} | {fmt(r['numpy'])} | {ratio('main', 'per_step')} | "
            f"{ratio('main', 'numpy')} | {r['world_s_per_s']:,.0f} |"
        )
    if gen:
        lines.append(
            f"\nOne GA generation ({gen[0]:,} op-code genomes × {spec.name} × 10 s, fitness included): {gen[1]:.3f} s"
        )
    with open(args.out, "a") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
