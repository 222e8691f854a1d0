#!/usr/bin/env bash
# System packages the tests need, from Debian's archive:
#   chromium                         the report tests render pages in headless Chromium
#   libegl1 libopengl0 libgl1 ...    MuJoCo's offscreen EGL rendering (Meta-World video)
# Installs what is missing when we are root with apt; otherwise says what to install.
set -euo pipefail
pkgs=(chromium libegl1 libopengl0 libgl1 libegl-mesa0 libgl1-mesa-dri libgbm1)
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing Debian packages for the tests: ${missing[*]}"
  apt-get update -qq >/dev/null
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
else
  echo "missing system packages: ${missing[*]} (e.g. sudo apt-get install ${missing[*]})" >&2
  exit 1
fi
