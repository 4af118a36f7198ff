#!/usr/bin/env bash
# Install the Robotarium Python simulator V2 (API V2.0, setup.py 2.1.0) into a Python environment:
#   bash eval/install_robotarium_v2.sh [PIP] [SOURCE]
# PIP: the environment's pip (default .venv/bin/pip); SOURCE: a checkout of
# github.com/robotarium/robotarium_python_simulator (default ../shared/robotarium-v2 beside this
# repository, the copy at commit b23069e that CI uses; where there is none, that commit is cloned
# from GitHub). V2 is not on the package registry (its `robotarium-python-simulator` 0.0.0 is the
# retired V1 API), and its setup.py builds in place, so a read-only SOURCE is installed from a
# temporary copy. Needs numpy, matplotlib, cvxopt (the `robotarium` extra).
set -euo pipefail
cd "$(dirname "$0")/.."
PIP=${1:-.venv/bin/pip}
SRC=${2:-../shared/robotarium-v2}
COMMIT=b23069e
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
if [ -f "$SRC/setup.py" ]; then
  cp -r "$SRC" "$TMP/rps-v2"
  chmod -R u+w "$TMP/rps-v2"
else
  echo "install_robotarium_v2.sh: no simulator source at $SRC; cloning robotarium_python_simulator@$COMMIT" >&2
  git clone -q https://github.com/robotarium/robotarium_python_simulator "$TMP/rps-v2"
  git -C "$TMP/rps-v2" checkout -q "$COMMIT"
fi
"$PIP" install -q "$TMP/rps-v2"
