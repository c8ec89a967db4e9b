#!/usr/bin/env bash
# Set up crawlies on a fresh Debian/Ubuntu machine: system libraries for headless OpenGL (EGL/Mesa),
# a virtual environment in .venv, and crawlies installed into it (editable). Idempotent and quiet when
# everything is already there. Usage: bash scripts/setup.sh [--test]   (--test adds the test tools)
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
extras=""
[ "${1:-}" = "--test" ] && extras="[test]"

bash scripts/install_system_deps.sh

python=${PYTHON:-python3}
if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
  echo "crawlies needs Python >= 3.11 (found: $("$python" --version 2>&1)); set PYTHON=/path/to/python3.11" >&2
  exit 1
fi
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv" >&2
  "$python" -m venv .venv
fi
stamp=.venv/.crawlies-installed$extras
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ scripts/constraints.txt -nt "$stamp" ]; then
  echo "setup: installing crawlies$extras into .venv (first time: a few minutes)" >&2
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null
  # The tested versions (scripts/constraints.txt); where they cannot be installed, pyproject.toml's ranges.
  if ! log=$(.venv/bin/python -m pip install -q -e ".$extras" -c scripts/constraints.txt 2>&1); then
    echo "$log" | tail -n 3 >&2
    echo "setup: the tested versions in scripts/constraints.txt do not install here; installing the newest" \
         "versions pyproject.toml allows instead (results may differ from the committed ones)" >&2
    .venv/bin/python -m pip install -q -e ".$extras"
  fi
  # pyrender 0.1.45 pins PyOpenGL 3.1.0, which cannot pass ctypes pointers on Python >= 3.12 (CArgObject moved
  # to _ctypes; fixed in PyOpenGL 3.1.7): every frame fails there. Replace it.
  if .venv/bin/python -c 'import sys; sys.exit(sys.version_info < (3, 12))'; then
    log=$(.venv/bin/python -m pip install -q --no-deps "PyOpenGL==3.1.10" 2>&1) || { echo "$log" >&2; exit 1; }
  fi
  touch "$stamp"
fi
