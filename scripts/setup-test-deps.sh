#!/usr/bin/env bash
# What the tests need besides the build, installed once; each part is skipped when it is
# already here. From Debian's packages (apt-get, with sudo unless root): headless Chromium
# and its WebDriver (the dashboard's browser test), EGL and Mesa's software renderer
# (MuJoCo's offscreen frames: skill strips, the explorer). From PyPI: kubernetes-validate in
# a virtual environment under .deps/ (the Kubernetes manifests' schema check). The tests
# install nothing themselves: they fail naming this script when a part is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

packages=()
command -v chromedriver >/dev/null || packages+=(chromium chromium-driver)
[ -e /usr/share/glvnd/egl_vendor.d/50_mesa.json ] || packages+=(libegl1 libegl-mesa0 libgl1-mesa-dri)
if [ ${#packages[@]} -gt 0 ]; then
    sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    export DEBIAN_FRONTEND=noninteractive
    echo "setup-test-deps: apt-get install ${packages[*]}" >&2
    $sudo apt-get install -y --no-install-recommends "${packages[@]}" ||
        { $sudo apt-get update && $sudo apt-get install -y --no-install-recommends "${packages[@]}"; }
fi

# tests/k8s.rs reads this path (and the version) from here.
venv=.deps/k8s-validate
validator=kubernetes-validate==1.37.0
if [ ! -x "$venv/bin/kubernetes-validate" ]; then
    echo "setup-test-deps: pip install $validator into $venv" >&2
    rm -rf "$venv"
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet "$validator"
fi
