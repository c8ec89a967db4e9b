#!/usr/bin/env bash
# Set up (see scripts/setup.sh) and run the main job: evolve a built-in creature and render its MP4
# preview with the embedded defaults. Extra args go to `crawlies demo` (try --help or --quick).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/setup.sh
exec .venv/bin/crawlies demo "$@"
