#!/usr/bin/env bash
# Chromium for the report pages' browser test (tests/test_report.py), from Debian where this
# machine lets us install it; elsewhere the test is skipped and says why.
set -euo pipefail
if command -v chromium >/dev/null 2>&1 || [ -x /usr/lib/chromium/chromium ]; then
  exit 0
fi
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  echo "installing Chromium for the browser test (apt-get, about a minute) ..."
  apt-get install -y -q chromium >/dev/null 2>&1 \
    || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium >/dev/null 2>&1; } \
    || echo "warning: Chromium not installed; the browser test will be skipped" >&2
else
  echo "note: no Chromium and no root apt-get; the browser test will be skipped" >&2
fi
