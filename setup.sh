#!/usr/bin/env bash
# Set up scc-taichi on Debian: Vulkan for headless GGUI (lavapipe), a virtual environment, the packages,
# and the project itself (editable), which gives the command .venv/bin/scc-taichi.
set -euo pipefail
cd "$(dirname "$0")"
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
  need=()
  dpkg -s mesa-vulkan-drivers >/dev/null 2>&1 || need+=(mesa-vulkan-drivers libvulkan1)
  python3 -c "import ensurepip, venv" >/dev/null 2>&1 || need+=(python3-venv)
  if [ ${#need[@]} -gt 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
  fi
else
  echo "setup: not root or no apt-get: install mesa-vulkan-drivers yourself for GGUI frames (matplotlib is used otherwise)"
fi
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -r requirements.txt
.venv/bin/python -m pip install -q --disable-pip-version-check --no-deps -e .  # the command .venv/bin/scc-taichi
echo "setup: done ($(.venv/bin/python -c 'import taichi; print("taichi", taichi.__version__)' 2>/dev/null | tail -1))"
