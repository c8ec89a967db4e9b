"""Every CUDA kernel compiles for a Hopper GPU (sm_90) on a machine without one.

The CUDA paths run only where a GPU is present (the tests of test_tiled.py and test_unrolled.py then run
them on it), but Warp ships NVRTC, so their CUDA code generation and compilation can be checked on any
machine: a kernel edited and tested on the CPU's cooperative blocks alone (as the tiled kernel has been)
cannot reach a GPU with a CUDA-only compile error. This checks compilation only, not results.
"""

from __future__ import annotations

import pytest
import warp as wp
from conftest import arm_creature

from crawlies.kernels.aot import compile_for_arch, cubin_resources, nvrtc_archs

ARCH = 90  # the H100 / H200 the GPU benchmarks run on


pytestmark = pytest.mark.skipif(ARCH not in nvrtc_archs(), reason="this Warp build has no NVRTC for sm_90")


def _compile(kernel, tmp_path, block_dim: int | None = None) -> str:
    """PTX of ``kernel``'s module compiled for :data:`ARCH` (``block_dim``: the tile kernels' launch block)."""
    ptx = compile_for_arch(kernel, ARCH, tmp_path, block_dim=block_dim, ptx=True).read_text()
    assert f".target sm_{ARCH}" in ptx and ".entry" in ptx
    return ptx


@pytest.mark.parametrize("split", [False, True], ids=["gather", "split"])
@pytest.mark.parametrize("angular", [False, True], ids=["no-angular", "angular"])
def test_tiled_kernel_compiles_for_cuda(tmp_path, split, angular):
    """Each variant of the block-per-world kernel (both layouts, with and without angular springs)."""
    from crawlies.kernels.backends.tiled import _kernel

    ptx = _compile(_kernel(split, angular), tmp_path, block_dim=64)
    assert "bar.sync" in ptx  # the tiles' block-wide barriers are there, so this is the tiled code


def test_unrolled_kernels_compile_for_cuda(tmp_path):
    """The specialised kernel generated for a creature: for every controller kind on a small creature with
    every element kind (bones, muscles, passive and actuated angular springs, a claw), and for op-codes (the
    GA's default) on quadruped-3d."""
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.backends.unrolled import CONTROL_KINDS, CONTROL_OPCODES, unrolled_kernel

    for kind in CONTROL_KINDS:
        _compile(unrolled_kernel(arm_creature(3, claw=True), kind), tmp_path / f"arm-{kind}")
    _compile(unrolled_kernel(load_creature("quadruped-3d"), CONTROL_OPCODES), tmp_path / "quadruped-3d")


@pytest.mark.parametrize("module",
                         ["backends.fused", "backends.per_step", "gradient.step_kernels", "gradient.adjoints"])
def test_module_kernels_compile_for_cuda(tmp_path, module):
    """The fused and per-step rollouts and the differentiable path's kernels (forward and adjoint)."""
    import importlib

    mod = importlib.import_module(f"crawlies.kernels.{module}")
    kernels = [v for v in vars(mod).values() if isinstance(v, wp.Kernel)]
    assert kernels, f"no kernels found in crawlies.kernels.{module}"
    ptx = _compile(kernels[0], tmp_path)
    assert ptx.count(".entry") >= len(kernels)  # the module's every kernel (and its adjoint, if generated)


@wp.func_native("#if defined(__CUDA_ARCH__)\nnot_declared_in_cuda_code = a[0];\n#endif\n")
def _cuda_only_error(a: wp.array(dtype=float)): ...


@wp.kernel(module="unique")
def _cpu_only(a: wp.array(dtype=float)):
    _cuda_only_error(a)


def test_a_cuda_only_compile_error_is_caught(tmp_path):
    """The check can fail: a kernel that builds and runs on the CPU but whose CUDA code does not compile."""
    a = wp.zeros(1, dtype=float, device="cpu")
    wp.launch(_cpu_only, dim=1, inputs=[a], device="cpu")
    with pytest.raises(Exception, match="CUDA kernel build failed"):
        _compile(_cpu_only, tmp_path)


def test_cubin_resources_reads_register_counts(tmp_path):
    """A compiled kernel's registers per thread (1–255, sm_90's range) and stack, as scripts/cuda_resources.py
    prints them; a file that is not a cubin is an error."""
    from crawlies.kernels.backends.tiled import _kernel

    r = cubin_resources(compile_for_arch(_kernel(True, False), ARCH, tmp_path, block_dim=64))
    assert 1 <= r["registers"] <= 255 and r["stack_bytes"] >= 0
    (tmp_path / "x.cubin").write_bytes(b"not an ELF file")
    with pytest.raises(ValueError, match="not a 64-bit ELF"):
        cubin_resources(tmp_path / "x.cubin")
