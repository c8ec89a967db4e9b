"""CUDA diagnosis of the unrolled kernel: registers and local (spill) memory per thread from the CUDA
driver, and time per step by controller kind (none, cpg, opcodes) and by kernel option (launch bounds,
shared-memory spilling), for one creature at 4k, 16k and 64k worlds.

    python scripts/diag_unrolled.py [--creature quadruped-3d]     # CUDA only; one line per measurement
"""

from __future__ import annotations

import argparse
import ctypes
import sys
import time

import numpy as np

VARIANTS = (
    {},
    {"launch_bounds": (64, 8)},
    {"launch_bounds": (64, 12)},
    {"enable_cuda_smem_spilling": True, "launch_bounds": 64},
)


def _attributes(kernel, device: str) -> dict[str, int]:
    import warp as wp

    cuda = ctypes.CDLL("libcuda.so.1")
    hooks = kernel.module.get_kernel_hooks(kernel, wp.get_device(device))
    out = {}
    for name, code in (("regs", 4), ("local_bytes", 3)):  # CU_FUNC_ATTRIBUTE_NUM_REGS, _LOCAL_SIZE_BYTES
        v = ctypes.c_int()
        cuda.cuFuncGetAttribute(ctypes.byref(v), code, ctypes.c_void_p(hooks.forward))
        out[name] = v.value
    return out


def _control(kind: str, spec, cm, n: int, device: str):
    from crawlies.kernels.control import _empty_control, compile_control
    from crawlies.optim.genomes import CpgConfig, CpgProgram, OpcodeProgram

    rng = np.random.default_rng(0)
    if kind == "none":
        return _empty_control(device)
    if kind == "cpg":
        dim = CpgConfig().dimension(spec.channel_count)
        progs = [CpgProgram.from_vector(rng.random(dim), spec.channel_count) for _ in range(n)]
    else:
        progs = [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(n)]
    return compile_control(cm, progs, 1.0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--creature", default="quadruped-3d")
    parser.add_argument("--block-dim", type=int, default=64)
    args = parser.parse_args(argv)

    import warp as wp

    import crawlies.kernels.backends.unrolled as unrolled
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.backends.contract import new_state
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params

    if not wp.is_cuda_available():
        print("diag_unrolled: needs a CUDA device", file=sys.stderr)
        return 2
    device, bd = "cuda:0", args.block_dim
    spec = load_creature(args.creature)
    params = sim_params(SimOptions())
    for opts in VARIANTS:
        unrolled.KERNEL_OPTIONS.clear()
        unrolled.KERNEL_OPTIONS.update(opts)
        for kind in ("none", "cpg", "opcodes") if not opts else ("cpg",):
            for n in (4096, 16384, 65536):
                cm = compile_model([spec] * n, device)
                control = _control(kind, spec, cm, n, device)
                um = unrolled.prepare(cm)
                unrolled.rollout(um, control, params, new_state(cm), 2, block_dim=bd)
                best = float("inf")
                for _ in range(2):
                    state = new_state(cm)
                    wp.synchronize()
                    t0 = time.perf_counter()
                    unrolled.rollout(um, control, params, state, 1000, block_dim=bd)
                    wp.synchronize()
                    best = min(best, time.perf_counter() - t0)
                rate = n * 1000 * spec.spring_count / best / 1e9
                print(
                    f"{opts} {kind:8s} n={n:6d} {rate:7.2f} G spring-steps/s  {best / 1000 * 1e6:7.2f} us/step  "
                    f"{_attributes(um.kernel(control.kind), device)}",
                    flush=True,
                )
    unrolled.KERNEL_OPTIONS.clear()
    return 0


if __name__ == "__main__":
    sys.exit(main())
