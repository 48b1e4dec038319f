#!/usr/bin/env bash
# Creates .venv/ and installs posejax with its pinned dependencies, plus the
# Debian packages headless EGL rendering needs. Run by the Makefile.
set -euo pipefail
cd "$(dirname "$0")/.."
# The extras to install ("" for posejax alone, as `make demo` needs; e.g.
# test,bench,onnx for `make test`).
extras="${1-test}"

debs=(libegl1 libegl-mesa0 libgl1-mesa-dri)
missing=()
for d in "${debs[@]}"; do
  dpkg-query -W -f='${Status}' "$d" 2>/dev/null | grep -q "install ok installed" || missing+=("$d")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "installing Debian packages for headless rendering: ${missing[*]}"
    apt-get update -q
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}"
  else
    echo "error: headless rendering needs the Debian packages: ${missing[*]}" >&2
    echo "       install them as root: sudo apt-get install -y ${missing[*]}" >&2
    exit 1
  fi
fi

python=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || {
    echo "error: posejax needs Python >= 3.11; $python is $("$python" --version)" >&2; exit 1; }
  "$python" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
target="."
[ -n "$extras" ] && target=".[${extras}]"
.venv/bin/python -m pip install -q -c requirements.lock -e "$target"
if [[ ",${extras}," == *",onnx,"* ]]; then
  # jax2onnx declares orbax-checkpoint<0.11.37 (posejax pins 0.12) and
  # equinox, dm-pix, netron, huggingface-hub, none of which converting
  # these models imports (posejax/onnx_export.py): installed without them.
  .venv/bin/python -m pip install -q --no-deps "$(grep -i '^jax2onnx==' requirements.lock)"
fi
