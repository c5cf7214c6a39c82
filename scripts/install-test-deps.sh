#!/usr/bin/env bash
# Installs what the tests need beyond the Rust toolchain: Debian's Chromium and ChromeDriver
# for the dashboard's browser test (tests/e2e/browser.rs), schemathesis (PyPI) for the API fuzz
# test (tests/e2e/api_fuzz.rs), the mcap readers (PyPI) for the recording test
# (tests/e2e/recording.rs), prometheus_client (PyPI) for the metrics test (tests/e2e/metrics.rs), and a C compiler, iproute2 and util-linux for the SMR-program test
# (tests/e2e/smr_programs.rs: C clients in a network namespace), and Debian's postgresql for the
# PostgreSQL store's tests (server/tests/it/store.rs, through scripts/dev-postgres.sh). Safe to
# run again.
set -euo pipefail
if ! command -v schemathesis >/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check schemathesis
fi
echo "schemathesis: $(schemathesis --version 2>/dev/null || echo missing)"
# The independent MCAP reader of tests/e2e/recording.rs (scripts/mcap-summary.py).
if ! python3 -c "import mcap, mcap_protobuf" 2>/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check mcap mcap-protobuf-support
fi
echo "mcap (Python): $(python3 -c 'import importlib.metadata as m; print(m.version("mcap"), m.version("mcap-protobuf-support"))' 2>/dev/null || echo missing)"
# The reference Prometheus parser of tests/e2e/metrics.rs (scripts/metrics-parse.py).
if ! python3 -c "import prometheus_client" 2>/dev/null; then
  python3 -m pip install --quiet --disable-pip-version-check prometheus-client
fi
echo "prometheus_client: $(python3 -c 'import importlib.metadata as m; print(m.version("prometheus-client"))' 2>/dev/null || echo missing)"
missing=()
[ -x /usr/bin/chromium ] || missing+=(chromium)
[ -x /usr/bin/chromedriver ] || missing+=(chromium-driver)
command -v cc >/dev/null || missing+=(gcc libc6-dev)
command -v ip >/dev/null || missing+=(iproute2)
command -v unshare >/dev/null || missing+=(util-linux)
compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null || missing+=(postgresql)
if [ ${#missing[@]} -eq 0 ]; then
  echo "chromium, chromedriver, cc, ip, unshare, postgresql: installed ($(/usr/bin/chromium --version 2>/dev/null || true))"
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "installed: ${missing[*]}"
