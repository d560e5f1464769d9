#!/usr/bin/env bash
# gymnasium-robotics FetchPush steps/s on this machine, measured the way `strata bench env`
# measures strata's: raw mj_step rate, then 1, 8 and 32 environments stepped by one process
# with one batched (256, 256) policy forward per step. Installs its Python packages from
# PyPI into a virtual environment of its own (not part of strata or its tests).
set -euo pipefail
venv=${VENV:-/tmp/strata-python-bench}
[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
"$venv/bin/pip" install -q --disable-pip-version-check mujoco==3.17.0 gymnasium==1.4.0 gymnasium-robotics==1.4.2 numpy
exec "$venv/bin/python" "$(dirname "$0")/python_fetch_push.py" "$@"
