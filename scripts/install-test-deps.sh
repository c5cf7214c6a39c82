#!/usr/bin/env bash
# Installs what the tests need beyond the Rust toolchain: Debian's Chromium and ChromeDriver
# for the dashboard's browser test (tests/browser.rs), and schemathesis (PyPI) for the API
# fuzz test (tests/api_fuzz.rs). Safe to run again.
set -euo pipefail
if ! command -v schemathesis >/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check schemathesis
fi
echo "schemathesis: $(schemathesis --version 2>/dev/null || echo missing)"
if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
  echo "chromium and chromium-driver already installed: $(/usr/bin/chromium --version 2>/dev/null || true)"
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends chromium chromium-driver >/dev/null
echo "installed: $(/usr/bin/chromium --version 2>/dev/null || echo chromium)"
