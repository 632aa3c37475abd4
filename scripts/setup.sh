#!/usr/bin/env bash
# Set up blockrl on a fresh Debian machine (as root) or refresh an existing set-up (takes seconds then):
#   - the system libraries headless MuJoCo rendering needs (EGL/OSMesa on Mesa, ffmpeg for videos), when missing;
#   - a virtual environment at .venv in the repo root with blockrl installed editable with its dev extras.
set -euo pipefail
cd "$(dirname "$0")/.."

SYS_PKGS=(libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 ffmpeg)
missing=()
for p in "${SYS_PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "[setup] installing system packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv"
  "$PY" -m venv .venv
fi
stamp=.venv/.blockrl-installed
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ] || ! .venv/bin/python -c "import blockrl" 2>/dev/null; then
  echo "[setup] installing blockrl and its dependencies into .venv (a few minutes the first time)"
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e ".[dev]"
  echo "$want" > "$stamp"
fi
echo "[setup] ready: $(.venv/bin/python -c 'import blockrl, torch, torchrl, mujoco; print("blockrl", blockrl.__version__, "torch", torch.__version__, "torchrl", torchrl.__version__, "mujoco", mujoco.__version__)')"
