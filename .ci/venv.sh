#!/usr/bin/env bash
# Make (or refresh) the project venv at .venv from the pinned requirements.txt.
# Idempotent: does nothing when .venv already matches requirements.txt. The packages are
# installed by uv (from PyPI, pinned below): it resolves and unpacks in parallel and leaves
# byte-compiling to the first import, ~15 s of CPU against pip's ~70 s.
set -euo pipefail
cd "$(dirname "$0")/.."
UV_VERSION=0.13.8
stamp=.venv/.requirements.sha256
want=$( (cat requirements.txt; echo "uv $UV_VERSION") | sha256sum | cut -d' ' -f1)
if [ -x .venv/bin/python ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
python3 -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check "uv==$UV_VERSION"
.venv/bin/python -m uv pip install --quiet --python .venv/bin/python -r requirements.txt
touch .venv/COLCON_IGNORE   # colcon must not crawl the venv for packages
echo "$want" > "$stamp"
