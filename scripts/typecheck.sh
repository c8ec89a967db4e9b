#!/usr/bin/env bash
# Type-check the packages STYLE.md names (creatures/, optim/) with mypy (settings: pyproject.toml
# [tool.mypy]). pyproject.toml maps the top-level folders into the crawlies namespace, which mypy cannot
# follow, so it checks a temporary tree of links laid out as the installed package.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
tree=$(mktemp -d)
trap 'rm -rf "$tree"' EXIT
mkdir "$tree/crawlies"
for entry in "$root"/crawlies/*; do ln -s "$entry" "$tree/crawlies/"; done
for sub in creatures kernels optim render; do ln -s "$root/$sub" "$tree/crawlies/$sub"; done
cd "$tree"
"$root/.venv/bin/python" -m mypy --config-file "$root/pyproject.toml" -p crawlies.creatures -p crawlies.optim "$@"
