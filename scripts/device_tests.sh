#!/usr/bin/env bash
# The CUDA tests and a short throughput check on a GPU machine without internet, from this checkout:
# warp-lang and the extra wheels come from .whl/ (prepared by ../shared/tools/warp-wheel-parts, its parts
# already copied to /tmp/whl by earlier calls), the package is assembled in place (crawlies/ gets its mapped
# subpackages, as a wheel has them), and only the tests that run on cuda:0 are selected.
#   bash scripts/device_tests.sh OUT_DIR
set -euo pipefail
out=${1:?usage: device_tests.sh OUT_DIR}
mkdir -p /tmp/whl "$out"
cp .whl/warp.part.0* /tmp/whl/ 2>/dev/null || true
wheel=/tmp/whl/warp_lang-1.20.1-py3-none-manylinux_2_28_x86_64.whl
cat /tmp/whl/warp.part.0* > "$wheel"
python -m pip install -q --no-deps --no-index --target /tmp/site "$wheel" .whl/extra/*.whl 2>&1 | tail -2
export PYTHONPATH=/tmp/site:$PWD  # the scripts import crawlies from here, not from scripts/
for d in creatures kernels optim render; do rm -rf "crawlies/$d"; cp -r "$d" "crawlies/$d"; done
nvidia-smi -L | tee "$out/device.txt"
git log -1 --format='%h %s' >> "$out/device.txt" 2>/dev/null || true
python -m pytest -q -p no:cacheprovider -k "cuda or gpu" \
  tests/test_backends.py tests/test_tiled.py tests/test_unrolled.py tests/test_diff.py tests/test_evaluate.py \
  tests/test_physics.py tests/test_force_caps.py tests/test_loop_fitness.py tests/test_cuda_compile.py \
  tests/test_evolve.py tests/test_diff_adjoints.py tests/test_contact_feedback.py 2>&1 | tee "$out/pytest.txt" | tail -25
python scripts/bench_sim.py --device cuda --populations 1024,16384,262144 --no-numpy 2>&1 | tee "$out/bench_sim.txt" | tail -20
