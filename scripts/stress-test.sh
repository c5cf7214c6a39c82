#!/usr/bin/env bash
# Runs the whole test suite N times (default 10) with two busy loops pinning both cores, as on
# a loaded 2-core machine. Prints each pass's time and result; exits non-zero if any pass failed.
#   scripts/stress-test.sh [N]
set -uo pipefail
cd "$(dirname "$0")/.."
n="${1:-10}"
# Build first, unloaded, so every pass measures the tests and not the compiler.
cargo test --workspace --no-run --quiet || exit 1
busy() { while :; do :; done; }
busy & b1=$!
busy & b2=$!
trap 'kill "$b1" "$b2" 2>/dev/null' EXIT
if command -v taskset >/dev/null; then
  taskset -p -c 0 "$b1" >/dev/null
  taskset -p -c 1 "$b2" >/dev/null
fi
passed=0
for i in $(seq 1 "$n"); do
  start=$(date +%s)
  if cargo test --workspace --no-fail-fast --quiet >"/tmp/convoy-stress-$i.log" 2>&1; then
    result=pass
    passed=$((passed + 1))
  else
    result="FAIL (log: /tmp/convoy-stress-$i.log)"
  fi
  echo "pass $i/$n: $result in $(( $(date +%s) - start )) s"
done
echo "$passed passed, $((n - passed)) failed"
[ "$passed" -eq "$n" ]
