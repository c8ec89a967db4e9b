#!/usr/bin/env bash
# Build the API reference from the docstrings with pdoc (installed by `bash scripts/setup.sh --test`) into
# docs/api/ (git-ignored; open docs/api/index.html). Usage: bash scripts/build_api_docs.sh [OUT_DIR]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
out=${1:-"$root/docs/api"}
cd "$root"
# Run from outside the checkout's crawlies/ folder, so the installed package (with its mapped subpackages)
# is documented rather than the bare folder.
# Every module by name: pdoc does not list the submodules of a package whose __all__ names only its API.
modules=$(cd "$root" && for f in crawlies/*.py crawlies/commands/*.py creatures/*.py kernels/*.py optim/*.py render/*.py; do
  case $f in */__main__.py) continue ;; esac
  m=${f%.py}; m=${m%/__init__}; m=${m//\//.}
  case $m in crawlies*) echo "$m" ;; *) echo "crawlies.$m" ;; esac
done)
(cd "$(mktemp -d)" && "$root/.venv/bin/python" -m pdoc --docformat google --output-directory "$out" $modules)
echo "API reference: $out/index.html"
