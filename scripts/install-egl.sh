#!/usr/bin/env bash
# Debian's EGL and Mesa's software renderer, for MuJoCo's offscreen frames (the skill strips
# `strata train` writes, the dashboard's explorer, their tests); nothing when Mesa's EGL
# vendor file is already here.
set -euo pipefail
[ -e /usr/share/glvnd/egl_vendor.d/50_mesa.json ] && exit 0
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
export DEBIAN_FRONTEND=noninteractive
packages=(libegl1 libegl-mesa0 libgl1-mesa-dri)
$sudo apt-get install -y --no-install-recommends "${packages[@]}" ||
    { $sudo apt-get update && $sudo apt-get install -y --no-install-recommends "${packages[@]}"; }
