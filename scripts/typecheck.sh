#!/usr/bin/env bash
# Type-check crawlies with mypy (settings: pyproject.toml [tool.mypy]): every module directly in crawlies/
# (cli, evolve, runs, distributed, ...) and the packages crawlies.commands, crawlies.creatures,
# crawlies.kernels, crawlies.optim and crawlies.render. In the Warp kernel modules, per-module overrides
# in pyproject.toml turn off only the error codes that Warp's kernel language produces.
# pyproject.toml maps the top-level folders into the crawlies namespace, which mypy cannot follow, so it
# checks a temporary tree of links laid out as the installed package.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
tree=$(mktemp -d)
trap 'rm -rf "$tree"' EXIT
mkdir "$tree/crawlies"
for entry in "$root"/crawlies/*; do ln -s "$entry" "$tree/crawlies/"; done
for sub in creatures kernels optim render; do ln -s "$root/$sub" "$tree/crawlies/$sub"; done
targets=(-p crawlies.creatures -p crawlies.kernels -p crawlies.optim -p crawlies.render)
for module in "$root"/crawlies/*.py; do
    name=$(basename "$module" .py)
    if [[ $name == __init__ ]]; then targets+=(-m crawlies); else targets+=(-m "crawlies.$name"); fi
done
for package in "$root"/crawlies/*/__init__.py; do targets+=(-p "crawlies.$(basename "$(dirname "$package")")"); done
cd "$tree"
"$root/.venv/bin/python" -m mypy --config-file "$root/pyproject.toml" "${targets[@]}" "$@"
