#!/usr/bin/env bash
# Builds the robot's convoy: a statically linked binary with only the robot's commands (agent,
# doctor, scip), without the server, the simulator, SQLite or zip, for the SMRs' computers
# whatever their distribution's age.
#   scripts/build-robot.sh [--target x86_64|aarch64]
# Needs rustup (it adds the musl target the first time). aarch64 also needs Debian's
# gcc-aarch64-linux-gnu for the linker: `apt-get install gcc-aarch64-linux-gnu`.
# Prints where the binary is, its size and the build time.
set -euo pipefail
cd "$(dirname "$0")/.."
arch=x86_64
while [ $# -gt 0 ]; do
  case "$1" in
    --target) arch="${2:?--target needs x86_64 or aarch64}"; shift 2 ;;
    -h|--help) sed -n '2,8p' "$0"; exit 0 ;;
    *) echo "unknown argument: $1" >&2; exit 2 ;;
  esac
done
case "$arch" in
  x86_64|x86_64-unknown-linux-musl) triple=x86_64-unknown-linux-musl ;;
  aarch64|aarch64-unknown-linux-musl)
    triple=aarch64-unknown-linux-musl
    if ! command -v aarch64-linux-gnu-gcc >/dev/null; then
      echo "aarch64 needs a cross linker: apt-get install gcc-aarch64-linux-gnu" >&2
      exit 1
    fi
    export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_MUSL_LINKER=aarch64-linux-gnu-gcc
    ;;
  *) echo "--target must be x86_64 or aarch64, not $arch" >&2; exit 2 ;;
esac
if ! rustup target list --installed | grep -qx "$triple"; then
  echo "adding the Rust target $triple (once)" >&2
  rustup target add "$triple"
fi
# A plain static executable (not static-pie), which `file` calls "statically linked" and any
# loader runs; the price is no address randomisation of the binary itself.
flags_var="CARGO_TARGET_$(echo "$triple" | tr 'a-z-' 'A-Z_')_RUSTFLAGS"
export "$flags_var"="-C relocation-model=static -C target-feature=+crt-static"
start=$(date +%s)
cargo build --release --locked --no-default-features --target "$triple" --bin convoy
bin="target/$triple/release/convoy"
echo "built $bin: $(stat -c %s "$bin") bytes in $(( $(date +%s) - start )) s"
if command -v file >/dev/null; then file "$bin"; fi
