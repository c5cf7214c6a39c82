#!/usr/bin/env bash
# Runs a command inside a network namespace of its own whose loopback holds the robots'
# addresses, so a program with a robot's real address compiled in reaches the simulator
# (convoy sim serve --endpoints FILE) there, and no packet to that address leaves the machine:
# the namespace has no interface but its loopback.
#
#   scripts/smr-netns.sh ENDPOINTS.toml -- COMMAND [ARGS...]   addresses from the file's host = "..."
#   scripts/smr-netns.sh --addr 192.38.66.88 [--addr ...] -- COMMAND [ARGS...]
#   scripts/smr-netns.sh --check                                 can a namespace be made here?
#
# As root it uses `unshare --net`; otherwise `unshare --net --user --map-root-user` (needs
# unprivileged user namespaces). Needs util-linux (unshare) and iproute2 (ip).
set -euo pipefail

usage() {
  sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//' >&2
  exit 2
}

unshare_cmd=(unshare --net)
if [ "$(id -u)" -ne 0 ]; then unshare_cmd=(unshare --net --user --map-root-user); fi

if [ "${1:-}" = "--check" ]; then
  if ! command -v unshare >/dev/null || ! command -v ip >/dev/null; then
    echo "smr-netns: needs unshare (util-linux) and ip (iproute2)" >&2
    exit 1
  fi
  exec "${unshare_cmd[@]}" sh -c 'ip link set lo up && ip addr add 192.0.2.1/32 dev lo' 2>/dev/null
fi

addrs=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do
  case "$1" in
    --addr) [ $# -ge 2 ] || usage; addrs+=("$2"); shift 2 ;;
    -h|--help) usage ;;
    *)
      [ -r "$1" ] || { echo "smr-netns: cannot read endpoints file $1" >&2; exit 2; }
      while IFS= read -r a; do addrs+=("$a"); done < <(sed -n 's/.*host *= *"\([0-9.]*\)".*/\1/p' "$1" | sort -u)
      shift ;;
  esac
done
[ "${1:-}" = "--" ] || usage
shift
[ $# -gt 0 ] || usage
[ ${#addrs[@]} -gt 0 ] || { echo "smr-netns: no addresses given" >&2; exit 2; }

export SMR_NETNS_ADDRS="${addrs[*]}"
exec "${unshare_cmd[@]}" bash -c '
  set -e
  ip link set lo up
  for a in $SMR_NETNS_ADDRS; do
    # 127.0.0.0/8 is on the loopback already.
    case "$a" in 127.*) ;; *) ip addr add "$a/32" dev lo ;; esac
  done
  exec "$@"
' smr-netns "$@"
