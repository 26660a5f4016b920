#!/usr/bin/env bash
# Creates .venv and installs navmem with what it needs, on a fresh machine.
# Idempotent: make calls it only when pyproject.toml is newer than the stamp.
set -euo pipefail
cd "$(dirname "$0")/.."

# EGL through Mesa for the moderngl renderer (the numpy raycaster covers machines without it).
if ! ldconfig -p 2>/dev/null | grep -q libEGL_mesa; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    apt-get update -qq >/dev/null && \
      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri >/dev/null \
      || echo "setup: could not install the EGL packages; the numpy renderer will be used" >&2
  else
    echo "setup: EGL (Mesa) missing and not root; the numpy renderer will be used" >&2
  fi
fi

PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/pip install -q --upgrade pip >/dev/null
# The CPU wheel lies on local disk; installing it first keeps pip from pulling a CUDA build.
.venv/bin/pip install -q "torch==2.13.0"
.venv/bin/pip install -q -e ".[dev]"
touch .venv/.installed
