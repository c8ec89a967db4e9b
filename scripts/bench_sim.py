"""Simulator throughput: spring-steps per second of every forward path (the morphology-specialised
unrolled kernel, the generic fused kernel, the tiled block-per-world kernel on CUDA), the simple
per-step path and the NumPy reference, measured side by side in one run; plus one GA generation's
evaluation time and the device memory a world needs.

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

PATHS = ("unrolled", "tiled", "tiled-split", "fused", "per-step")


def _controls(spec, count: int, seed: int):
    from crawlies.optim.genomes import CpgConfig, CpgProgram

    rng = np.random.default_rng(seed)
    cfg = CpgConfig()
    return [
        CpgProgram.from_vector(rng.random(cfg.dimension(spec.channel_count)), spec.channel_count) for _ in range(count)
    ]


def _setup(spec, count: int, steps: int, device: str, seed: int = 0):
    from crawlies.kernels.control import compile_control
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params

    cm = compile_model([spec] * count, device)
    return cm, compile_control(cm, _controls(spec, count, seed), steps * 1e-3), sim_params(SimOptions())


def _launcher(path: str, cm, control, params, block_dim: int = 64):
    """A function (state, steps) running one rollout of ``path`` on a compiled population."""
    from crawlies.kernels.backends import backend, tiled, unrolled

    if path in ("tiled", "tiled-split"):
        tm = tiled.prepare(cm, block_dim=block_dim, split=path == "tiled-split")
        return lambda state, n: tiled.rollout(tm, control, params, state, n)
    if path == "unrolled":
        um = unrolled.prepare(cm)
        return lambda state, n: unrolled.rollout(um, control, params, state, n, block_dim=block_dim)
    chosen = backend(path)
    model = chosen.prepare(cm)
    return lambda state, n: chosen.rollout(model, control, params, state, n)


def bench_warp(spec, count: int, steps: int, device: str, *, path: str, repeats: int = 1, block_dim: int = 64) -> float:
    """Best wall time [s] of ``steps`` steps for ``count`` worlds (compile and warm-up excluded).

    ``path``: ``unrolled`` (morphology-specialised, one thread per world), ``fused`` (generic, one thread
    per world), ``per-step`` (one launch per step), ``tiled`` (one block per world; CUDA) or ``tiled-split``
    (the same, each lane also owning one spring: ``build_incidence(split=True)``).
    """
    import warp as wp

    from crawlies.kernels.backends.contract import new_state

    cm, control, params = _setup(spec, count, steps, device)
    launch = _launcher(path, cm, control, params, block_dim)

    def run(n_steps):
        state = new_state(cm)
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        launch(state, n_steps)
        wp.synchronize_device(device)
        return time.perf_counter() - t0

    run(2)
    return min(run(steps) for _ in range(repeats))


def memory_per_world(spec, count: int, device: str) -> tuple[float, float | None]:
    """Bytes of device arrays per world an evaluation allocates (model, state, op-code controller), and,
    on CUDA, the measured drop in free device memory per world when they are allocated."""
    import warp as wp

    from crawlies.kernels.backends.contract import new_state
    from crawlies.kernels.control import compile_control
    from crawlies.kernels.model import compile_model
    from crawlies.optim.genomes import OpcodeProgram

    rng = np.random.default_rng(0)
    progs = [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(count)]
    gpu = device.startswith("cuda")
    wp.synchronize_device(device)
    free0 = wp.get_device(device).free_memory if gpu else None
    cm = compile_model([spec] * count, device)
    control = compile_control(cm, progs, 10.0)
    state = new_state(cm)
    wp.synchronize_device(device)
    measured = None if not gpu else (free0 - wp.get_device(device).free_memory) / count
    total = 0
    for struct in (cm.model, control, state):
        for name in struct._cls.vars:
            a = getattr(struct, name)
            if isinstance(a, wp.array):
                total += a.capacity
    return total / count, measured


def bench_generation(spec, population: int, device: str, seconds: float = 10.0, path: str = "auto") -> float:
    """Wall time [s] of one GA generation's evaluation: ``population`` op-code genomes × ``seconds``, after a
    first generation of the same size (as in a run: the model for that batch size is compiled once)."""
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.tasks import Task
    from crawlies.optim.genomes import OpcodeProgram

    rng = np.random.default_rng(0)
    progs = [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(population)]
    ev = Evaluator(spec, Task("walk"), seconds=seconds, device=device, path=path)
    ev.evaluate(progs[::-1])  # the same batch size, other genomes per world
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


def bench_sharded(spec, count: int, steps: int, threads: int, path: str = "unrolled", repeats: int = 1) -> float:
    """CPU: best wall time [s] of ``path`` over ``threads`` shards launched from as many Python threads (as
    the Evaluator does)."""
    from concurrent.futures import ThreadPoolExecutor

    import warp as wp

    from crawlies.kernels.backends.contract import new_state

    bounds = np.linspace(0, count, threads + 1).round().astype(int)
    shards = []
    for a, b in itertools.pairwise(bounds):
        cm, control, params = _setup(spec, int(b - a), steps, "cpu", seed=int(a))
        shards.append((cm, _launcher(path, cm, control, params)))
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(lambda sh: sh[1](new_state(sh[0]), 2), shards))
        best = float("inf")
        for _ in range(repeats):
            states = [new_state(cm) for cm, _ in shards]
            t0 = time.perf_counter()
            list(pool.map(lambda k, states=states: shards[k][1](states[k], steps), range(threads)))
            wp.synchronize_device("cpu")
            best = min(best, time.perf_counter() - t0)
        return best


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    parser.add_argument("--creature", default="quadruped-3d", help="built-in name or file (default: quadruped-3d)")
    parser.add_argument("--populations", default=None, help="comma-separated world counts")
    parser.add_argument("--steps", type=int, default=1000, help="steps per rollout (default: 1000 = 1 s)")
    parser.add_argument(
        "--generation",
        type=int,
        default=None,
        help="also time one GA generation of this many genomes x 10 s (default: 256 CPU, 4096 GPU; 0: skip)",
    )
    parser.add_argument(
        "--block-dim", type=int, default=64, help="CUDA threads per block of the tiled and unrolled paths (default 64)"
    )
    parser.add_argument(
        "--paths",
        default=None,
        help=f"comma-separated paths to time, of {', '.join(PATHS)} "
        "(default: unrolled,fused,per-step on the CPU; unrolled,tiled,fused,per-step on CUDA)",
    )
    parser.add_argument("--no-numpy", action="store_true", help="skip the NumPy reference")
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, for tests")
    parser.add_argument("--out", default=None, help="append a Markdown table to this file")
    return parser


def _populations(args: argparse.Namespace, gpu: bool) -> list[int]:
    if args.populations:
        return [int(p) for p in args.populations.split(",")]
    if args.smoke:
        return [1, 8]
    return [1024, 4096, 16384, 65536, 262144] if gpu else [1, 64, 1024]


def _paths(args: argparse.Namespace, gpu: bool, parser: argparse.ArgumentParser) -> list[str]:
    """The ``--paths`` to time (exits with a usage error naming a path that is not one of :data:`PATHS`)."""
    if args.paths:
        paths = [p for p in args.paths.split(",") if p]
    else:
        paths = ["unrolled", "tiled", "fused", "per-step"] if gpu else ["unrolled", "fused", "per-step"]
    for p in paths:
        if p not in PATHS:
            parser.error(f"--paths: expected a comma-separated subset of {', '.join(PATHS)}, got {p!r}")
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)

    from crawlies.creatures.format import load_creature
    from crawlies.kernels.simulate import resolve_device

    device = resolve_device("cuda" if args.device == "cuda" else args.device)
    gpu = device.startswith("cuda")
    spec = load_creature(args.creature)
    paths = _paths(args, gpu, parser)
    steps = 50 if args.smoke else args.steps
    rows = [_throughput_row(args, spec, n, steps, device, paths) for n in _populations(args, gpu)]
    gen = [] if args.smoke or args.generation == 0 else _generation_times(args, spec, device, paths)
    mem_worlds = 8 if args.smoke else (65536 if gpu else 4096)
    mem = memory_per_world(spec, mem_worlds, device)
    print(
        f"device memory per world: {mem[0]:,.0f} B allocated"
        + (f", {mem[1]:,.0f} B measured" if mem[1] is not None else ""),
        flush=True,
    )
    if args.out:
        _write(args, rows, paths, spec, device, steps, gen, mem, mem_worlds)
    return 0


def _throughput_row(args: argparse.Namespace, spec, n: int, steps: int, device: str, paths: list[str]) -> dict:
    """Spring-steps per second of every path, two CPU threads and the NumPy reference for ``n`` worlds (``None``:
    not measured), printed as one line."""
    gpu = device.startswith("cuda")
    springs = spec.spring_count
    row: dict = {"population": n}
    for path in paths:
        k = steps
        if path == "per-step" and n >= 65536:
            k = min(steps, 200)  # launch-bound: a shorter run gives the same rate
        if path in ("per-step", "fused") and not gpu and n > 1024 and not args.smoke:
            row[path] = None
            continue
        t = bench_warp(spec, n, k, device, path=path, repeats=1 if args.smoke else 2, block_dim=args.block_dim)
        row[path] = n * k * springs / t
    row["two_threads"] = None
    if not gpu and n >= 2 and "unrolled" in paths:
        t = bench_sharded(spec, n, steps, 2, repeats=1 if args.smoke else 2)  # best of as many as 1 thread
        row["two_threads"] = n * steps * springs / t
    ref_steps = max(steps // 10, 5)
    row["numpy"] = None
    if not (args.no_numpy or n > 4096):
        row["numpy"] = n * ref_steps * springs / bench_numpy(spec, n, ref_steps)
    cols = [*paths, "two_threads", "numpy"]
    best = max(row[p] or 0.0 for p in paths)
    print(
        f"{n:>8} worlds  "
        + "  ".join(f"{c} {row[c] / 1e6:9.1f} M" for c in cols if row.get(c) is not None)
        + f"  spring-steps/s  ({n and best / springs * 1e-3:,.0f} world-s/s at best)",
        flush=True,
    )
    return row


def _generation_times(args: argparse.Namespace, spec, device: str, paths: list[str]) -> list[tuple[int, str, float]]:
    """(population, label, seconds) of one GA generation per Evaluator path, and of its host work alone; each
    printed as one line."""
    gpu = device.startswith("cuda")
    gen = []
    population = args.generation or (4096 if gpu else 256)
    for path in ["auto", *([p for p in ("unrolled", "tiled") if p in paths] if gpu else [])]:
        t = bench_generation(spec, population, device, path=path)
        gen.append((population, f" × 10 s, fitness included, Evaluator path {path}", t))
        print(f"GA generation ({path} path): {population} x {spec.name} x 10 s evaluated in {t:.3f} s", flush=True)
    # The same evaluate with 1-step rollouts: what a generation costs besides the kernel (compiling the
    # controllers, fresh state, copies, scoring).
    t = bench_generation(spec, population, device, seconds=0.001)
    gen.append((population, ", host work alone: the same evaluate with 1-step rollouts", t))
    print(f"GA generation host work: {population} x {spec.name} x 1 step evaluated in {t:.3f} s", flush=True)
    if gpu and population != 256:
        t = bench_generation(spec, 256, device, path="auto")
        gen.append((256, " × 10 s, fitness included, Evaluator path auto", t))
        print(f"GA generation (auto path): 256 x {spec.name} x 10 s evaluated in {t:.3f} s", flush=True)
    return gen


def _write(args, rows, paths, spec, device, steps, gen, mem, mem_worlds) -> None:
    import warp as wp

    gpu = device.startswith("cuda")
    name = wp.get_device(device).name if gpu else platform.processor() or platform.machine()
    fmt = lambda v: "-" if v is None else f"{v / 1e6:,.1f}"  # noqa: E731
    cols = [*paths, "two_threads", "numpy"]
    titles = {
        "unrolled": "unrolled (specialised)",
        "fused": "fused (generic)",
        "tiled": "tiled (block/world)",
        "tiled-split": "tiled, split (lane/element)",
        "per-step": "per-step launches",
        "two_threads": "2 CPU threads (unrolled)",
        "numpy": "NumPy reference",
    }
    lines = [
        f"\n## {spec.name} ({spec.node_count} nodes, {spec.spring_count} springs) on {device} ({name})\n",
        f"- date: {datetime.date.today().isoformat()}; warp {wp.config.version}; python {platform.python_version()}",
        f"- command: `python scripts/bench_sim.py {' '.join(sys.argv[1:])}`",
        f"- {steps} steps per rollout, random CPG actuation; M spring-steps/s (higher is better)"
        + (f"; CUDA block_dim {args.block_dim}" if gpu else "")
        + "\n",
        "| population | "
        + " | ".join(titles[c] for c in cols)
        + " | best / per-step | 2 threads / 1 | world-s per s |",
        "|---:|" + "---:|" * (len(cols) + 3),
    ]
    for r in rows:
        best = max((r[p] or 0.0) for p in paths)
        step = r.get("per-step")
        one, two = r.get("unrolled"), r["two_threads"]
        lines.append(
            f"| {r['population']:,} | "
            + " | ".join(fmt(r.get(c)) for c in cols)
            + f" | {f'{best / step:.1f}×' if step else '-'} | "
            + (f"{two / one:.2f}× | " if two and one else "- | ")
            + f"{best / spec.spring_count * 1e-3:,.0f} |"
        )
    for population, label, t in gen:
        lines.append(
            f"\nOne GA generation ({population:,} op-code genomes × {spec.name}{label}): {t:.3f} s"
        )
    lines.append(
        f"\nDevice memory per world (model + state + op-code controller arrays, {mem_worlds:,} worlds): {mem[0]:,.0f} B"
        + (f"; measured drop in free device memory: {mem[1]:,.0f} B per world" if mem[1] is not None else "")
        + (
            f"; so an 80 GB card (95 % usable) holds about {0.95 * 80e9 / max(mem[0], mem[1]) / 1e6:,.1f} M worlds"
            if mem[1]
            else ""
        )
    )
    with open(args.out, "a") as fh:
        fh.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
