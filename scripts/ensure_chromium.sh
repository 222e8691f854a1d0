#!/usr/bin/env bash
# The report tests render pages in headless Chromium (Debian's package). Install it when
# missing and we are allowed to (root with apt); otherwise say how.
set -euo pipefail
if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then
  exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing Debian's chromium for the report tests ..."
  apt-get update -qq >/dev/null
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
else
  echo "chromium is missing: install it (e.g. sudo apt-get install chromium) to run the report tests" >&2
  exit 1
fi
