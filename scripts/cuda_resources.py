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
import struct
import sys
import tempfile
from pathlib import Path

EIATTR_REGCOUNT = 0x2F
EIATTR_MIN_STACK_SIZE = 0x12


def _sections(blob: bytes) -> dict[str, bytes]:
    """Name -> contents of every section of a 64-bit little-endian ELF file."""
    if blob[:5] != b"\x7fELF\x02":
        raise ValueError("not a 64-bit ELF file")
    (shoff,) = struct.unpack_from("<Q", blob, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", blob, 0x3A)
    headers = [struct.unpack_from("<IIQQQQIIQQ", blob, shoff + i * shentsize) for i in range(shnum)]
    names = headers[shstrndx][4]

    def name(offset: int) -> str:
        start = names + offset
        return blob[start : blob.index(b"\0", start)].decode()

    return {name(h[0]): blob[h[4] : h[4] + h[5]] for h in headers}


def resources(cubin: Path) -> dict[str, int]:
    """{"registers": n, "stack_bytes": n} of the single kernel in ``cubin`` (the largest when several)."""
    info = _sections(cubin.read_bytes()).get(".nv.info", b"")
    found: dict[int, int] = {}
    i = 0
    while i + 2 <= len(info):
        fmt, attr = info[i], info[i + 1]
        if fmt == 0x04:  # EIFMT_SVAL: a 2-byte size, then the payload (symbol index, value)
            (size,) = struct.unpack_from("<H", info, i + 2)
            payload = info[i + 4 : i + 4 + size]
            i += 4 + size
            if attr in (EIATTR_REGCOUNT, EIATTR_MIN_STACK_SIZE) and len(payload) >= 8:
                _, value = struct.unpack_from("<II", payload)
                found[attr] = max(found.get(attr, 0), value)
        elif fmt == 0x03:  # EIFMT_HVAL: a 2-byte value
            i += 4
        else:  # EIFMT_NVAL: no value
            i += 2
    if EIATTR_REGCOUNT not in found:
        raise ValueError(f"{cubin}: no register count in its .nv.info section")
    return {"registers": found[EIATTR_REGCOUNT], "stack_bytes": found.get(EIATTR_MIN_STACK_SIZE, 0)}


def compile_cubin(kernel, arch: int, out: Path, block_dim: int | None = None) -> Path:
    """``kernel``'s module compiled to a cubin for ``arch`` under ``out`` (its options restored after)."""
    import warp as wp

    module = kernel.module
    saved = dict(module.options)
    if block_dim is not None:
        module.options["block_dim"] = block_dim
    try:
        (path,) = wp.compile_aot_module(module, arch=arch, use_ptx=False, module_dir=out)
    finally:
        module.options.clear()
        module.options.update(saved)
    return Path(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arch", type=int, default=90, help="GPU architecture (90: H100, H200)")
    parser.add_argument("--creature", default="quadruped-3d")
    args = parser.parse_args(argv)

    import warp as wp

    wp.config.quiet = True
    wp.init()
    if args.arch not in (getattr(wp._src.context.runtime, "nvrtc_supported_archs", None) or ()):
        print(f"cuda_resources: error: this Warp build cannot compile for sm_{args.arch}", file=sys.stderr)
        return 2
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.tiled import _kernel
    from crawlies.kernels.unrolled import CONTROL_OPCODES, unrolled_kernel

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
            r = resources(compile_cubin(kernel, args.arch, Path(tmp) / str(k), block_dim))
            print(f"{label:34s} registers {r['registers']:3d}  stack {r['stack_bytes']:4d} B", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
