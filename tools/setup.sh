#!/usr/bin/env bash
# Set up wvn in ./.venv on a fresh machine: system libraries for offscreen MuJoCo rendering,
# the CPU build of PyTorch, then wvn with its simulator and development extras.
# Needs only the package registries (Debian, PyPI). Safe to rerun.
set -euo pipefail
cd "$(dirname "$0")/.."

mesa_pkgs=(libegl1 libgl1 libgl1-mesa-dri libosmesa6 libglx-mesa0)
missing=()
for p in "${mesa_pkgs[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if ((${#missing[@]})); then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "setup: missing Debian packages for offscreen rendering: ${missing[*]} (install them as root)" >&2
  fi
fi

python3 -m venv .venv
.venv/bin/pip install -q --upgrade pip
.venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e '.[sim,dev]'
echo "setup: done; activate with 'source .venv/bin/activate'"
