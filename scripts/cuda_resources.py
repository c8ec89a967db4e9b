"""Registers and stack per thread of the CUDA rollout kernels, compiled for a GPU architecture through Warp's
NVRTC: no GPU needed.

    python scripts/cuda_resources.py [--arch 90] [--creature quadruped-3d]

One line per kernel variant: the tiled kernel in both layouts (without angular springs, as every built-in
creature) at the block sizes the CUDA evaluator uses, and the unrolled kernel generated for the creature
with op-codes. Read from the compiled cubin's ``.nv.info`` section (EIATTR_REGCOUNT and
EIATTR_MIN_STACK_SIZE), as ``cuobjdump --dump-resource-usage`` reports them.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arch", type=int, default=90, help="GPU architecture (90: H100, H200)")
    parser.add_argument("--creature", default="quadruped-3d")
    args = parser.parse_args(argv)

    import warp as wp

    wp.config.quiet = True
    wp.init()
    from crawlies.kernels.aot import compile_for_arch, cubin_resources, nvrtc_archs

    if args.arch not in nvrtc_archs():
        print(f"cuda_resources: error: this Warp build cannot compile for sm_{args.arch}", file=sys.stderr)
        return 2
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.backends.tiled import _kernel
    from crawlies.kernels.backends.unrolled import CONTROL_OPCODES, unrolled_kernel

    try:
        spec = load_creature(args.creature)
    except (OSError, ValueError) as exc:
        print(f"cuda_resources: error: {exc}", file=sys.stderr)
        return 2
    variants = [(f"tiled gather, block {b}", _kernel(False, False), b) for b in (16, 64)]
    variants += [(f"tiled split, block {b}", _kernel(True, False), b) for b in (64, 128)]
    variants += [(f"unrolled {spec.name} op-codes", unrolled_kernel(spec, CONTROL_OPCODES), None)]
    print(f"# CUDA kernels compiled for sm_{args.arch} (NVRTC, warp {wp.__version__}): per thread")
    with tempfile.TemporaryDirectory() as tmp:
        for k, (label, kernel, block_dim) in enumerate(variants):
            r = cubin_resources(compile_for_arch(kernel, args.arch, Path(tmp) / str(k), block_dim=block_dim))
            print(f"{label:34s} registers {r['registers']:3d}  stack {r['stack_bytes']:4d} B", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
