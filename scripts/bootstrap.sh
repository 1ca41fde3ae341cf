#!/usr/bin/env bash
# Create .venv with a Python 3.12 found on this machine and install dvrk-twin into it (editable,
# with the dev tools and the ROS 2 extra, so that the tests run the ROS 2 path too). Safe to
# rerun: it only (re)installs when pyproject.toml or this script changed.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=.venv
stamp=$venv/.installed

find_python() {
  if command -v python3.12 >/dev/null 2>&1 && python3.12 -c 'import sys; assert sys.version_info[:2] == (3, 12)' 2>/dev/null; then
    command -v python3.12; return
  fi
  if command -v pyenv >/dev/null 2>&1; then
    local v
    for v in $(pyenv versions --bare 2>/dev/null | grep -E '^3\.12(\.|$)' | sort -V -r); do
      PYENV_VERSION=$v pyenv which python3.12 2>/dev/null && return
    done
  fi
  for p in "$HOME"/.pyenv/versions/3.12*/bin/python3.12 /usr/bin/python3.12 /usr/local/bin/python3.12; do
    [ -x "$p" ] && { echo "$p"; return; }
  done
  echo "error: dvrk-twin needs Python 3.12 (lerobot 0.6.1 requires it); install it, e.g. 'pyenv install 3.12'" >&2
  exit 1
}

# torchcodec (used by lerobot's datasets) needs FFmpeg's shared libraries; install them where we can.
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && ! ldconfig -p | grep -q libavformat.so.59; then
  echo "installing FFmpeg libraries for torchcodec (apt-get) ..."
  (apt-get install -y -q libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4 >/dev/null 2>&1 \
    || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4 >/dev/null 2>&1; }) \
    || echo "warning: FFmpeg libraries not installed; lerobot falls back to pyav" >&2
fi

if [ ! -x $venv/bin/python ]; then
  py=$(find_python)
  echo "creating $venv with $py"
  "$py" -m venv $venv
fi
# PyBullet has no wheel for Python 3.12, so pip builds it; only with numpy importable at build
# time does getCameraImage return numpy arrays instead of a tuple of 200,704 ints per picture.
pybullet_has_numpy() {
  $venv/bin/python -c 'import sys, pybullet; sys.exit(0 if pybullet.isNumpyEnabled() else 1)' >/dev/null 2>&1
}
build_pybullet_with_numpy() {
  pybullet_has_numpy && return
  echo "building PyBullet with numpy (4-15 minutes on 2 cores) ..."
  $venv/bin/python -m pip install -q "numpy<2.3" setuptools wheel
  $venv/bin/python -m pip install -q --no-build-isolation --no-cache-dir --force-reinstall --no-deps "pybullet>=3.2.6"
}
plugin=integrations/lerobot_env_dvrk_twin  # lerobot's env plug-in, a distribution of its own
if [ ! -f $stamp ] || [ pyproject.toml -nt $stamp ] || [ $plugin/pyproject.toml -nt $stamp ] || [ "$0" -nt $stamp ]; then
  build_pybullet_with_numpy
  echo "installing dvrk-twin and its dependencies into $venv (first time: about 3-5 minutes) ..."
  $venv/bin/python -m pip install --progress-bar on -q -e ".[dev,ros2]"
  $venv/bin/python -m pip install -q --no-deps --no-build-isolation -e $plugin
  build_pybullet_with_numpy  # again, should the install have changed numpy
  pybullet_has_numpy || { echo "error: PyBullet was built without numpy" >&2; exit 1; }
  touch $stamp
fi
