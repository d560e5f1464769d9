#!/usr/bin/env bash
# Debian's headless Chromium and its WebDriver, for the dashboard's browser test
# (tests/browser.rs); nothing when chromedriver is already here.
set -euo pipefail
command -v chromedriver >/dev/null && exit 0
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
export DEBIAN_FRONTEND=noninteractive
packages=(chromium chromium-driver)
$sudo apt-get install -y --no-install-recommends "${packages[@]}" ||
    { $sudo apt-get update && $sudo apt-get install -y --no-install-recommends "${packages[@]}"; }
