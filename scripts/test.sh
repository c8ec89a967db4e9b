#!/usr/bin/env bash
# Set up (see scripts/setup.sh) and run the whole test suite plus the linter and the type checker. Extra args go
# to pytest.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/setup.sh --test
.venv/bin/ruff check .
bash scripts/typecheck.sh
.venv/bin/python -m pytest "$@"
