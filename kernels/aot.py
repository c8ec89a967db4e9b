"""Ahead-of-time CUDA compilation through Warp's NVRTC, which needs no GPU: a CUDA kernel can be checked to
compile, and its resources per thread read, on any machine (``tests/test_cuda_compile.py``,
``scripts/cuda_resources.py``)."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import warp as wp


def nvrtc_archs() -> tuple[int, ...]:
    """GPU architectures this Warp build can compile for (empty without NVRTC)."""
    from crawlies.kernels.simulate import init_warp

    init_warp()
    return tuple(getattr(wp._src.context.runtime, "nvrtc_supported_archs", None) or ())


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


def cubin_resources(cubin: str | os.PathLike[str]) -> dict[str, int]:
    """{"registers": n, "stack_bytes": n} of the single kernel in ``cubin`` (the largest when several)."""
    info = _sections(Path(cubin).read_bytes()).get(".nv.info", b"")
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


def compile_for_arch(
    kernel, arch: int, out: str | os.PathLike[str], *, block_dim: int | None = None, ptx: bool = False
) -> Path:
    """``kernel``'s module compiled for ``arch`` under ``out``: a cubin, or PTX text with ``ptx``. ``block_dim``:
    the block a tile kernel is launched with (a compile-time constant of its module). The module's options are
    restored after, so its CPU launches are unaffected.

    Raises:
        RuntimeError: NVRTC rejected the generated CUDA code (Warp's message).
    """
    module = kernel.module
    saved = dict(module.options)
    if block_dim is not None:
        module.options["block_dim"] = block_dim
    try:
        (path,) = wp.compile_aot_module(module, arch=arch, use_ptx=ptx, module_dir=out)
    finally:
        module.options.clear()
        module.options.update(saved)
    return Path(path)
