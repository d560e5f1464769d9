#!/usr/bin/env bash
# Do strata's MuJoCo environments behave as the Python originals? Records episodes of
# gymnasium-robotics 1.4.2 and gymnasium 1.4.0 (on the mujoco 3.17.0 Python package,
# installed from PyPI into a virtual environment of its own), then replays them in strata
# from the same MuJoCo state with the same actions and prints the largest observation
# difference per environment. Usage: scripts/parity.sh [OUT.json]
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${VENV:-/tmp/strata-python-bench}
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q --disable-pip-version-check mujoco==3.17.0 gymnasium==1.4.0 gymnasium-robotics==1.4.2 numpy
out=$(realpath -m "${1:-/tmp/strata-parity.json}")
# Python's MuJoCo writes MUJOCO_LOG.TXT into its working directory: not this repository.
(cd "$(dirname "$out")" && "$venv/bin/python" "$OLDPWD/scripts/parity.py" "$out")
cargo run --release -q -j 2 -p strata-actor --example replay -- "$out"
