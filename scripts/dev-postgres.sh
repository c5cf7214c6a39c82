#!/usr/bin/env bash
# A throwaway local PostgreSQL cluster from Debian's postgresql package, for tests and
# benches: initdb and pg_ctl in a temporary directory, on a free loopback port, trust
# authentication for the local user only. Prints the cluster's URL on stdout (the only line
# there); progress goes to stderr.
#
#   url=$(scripts/dev-postgres.sh)            # start; its directory is $TMPDIR/convoy-pg-PORT
#   scripts/dev-postgres.sh stop "$url"       # stop it and remove its directory
#   scripts/dev-postgres.sh restart "$url"    # stop and start it again on the same port
#   scripts/dev-postgres.sh down "$url"       # stop it, keeping its data (the store away)
#   scripts/dev-postgres.sh up "$url"         # start it again after `down`
set -euo pipefail

bin_dir() {
    local d
    for d in /usr/lib/postgresql/*/bin; do
        [ -x "$d/initdb" ] && { echo "$d"; return; }
    done
    if command -v initdb >/dev/null; then dirname "$(command -v initdb)"; return; fi
    echo "dev-postgres: initdb not found; install Debian's postgresql package (apt-get install postgresql)" >&2
    exit 2
}

# The cluster's directory from its URL's port.
dir_of() {
    local url=$1
    local port=${url##*:}
    port=${port%%/*}
    local dir="${TMPDIR:-/tmp}/convoy-pg-$port"
    [ -d "$dir/data" ] || { echo "dev-postgres: no cluster at $dir" >&2; exit 2; }
    echo "$dir"
}

BIN=$(bin_dir)
# PostgreSQL refuses to run as root: the cluster belongs to the postgres user then.
run() {
    if [ "$(id -u)" = 0 ]; then
        runuser -u postgres -- "$@"
    else
        "$@"
    fi
}

case "${1:-start}" in
start)
    port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    dir="${TMPDIR:-/tmp}/convoy-pg-$port"
    mkdir -m 755 "$dir"
    if [ "$(id -u)" = 0 ]; then chown postgres "$dir"; fi
    user=$( [ "$(id -u)" = 0 ] && echo postgres || id -un )
    echo "dev-postgres: initdb in $dir/data" >&2
    run "$BIN/initdb" -D "$dir/data" -U "$user" --auth=trust --encoding=UTF8 --no-sync >/dev/null
    echo "dev-postgres: starting on 127.0.0.1:$port" >&2
    run "$BIN/pg_ctl" -D "$dir/data" -l "$dir/log" -w \
        -o "-p $port -k $dir -c listen_addresses=127.0.0.1 -c fsync=on" start >/dev/null
    run "$BIN/psql" -h "$dir" -p "$port" -U "$user" -d postgres -qc "CREATE DATABASE convoy" >/dev/null
    echo "postgres://$user@127.0.0.1:$port/convoy"
    ;;
stop)
    dir=$(dir_of "${2:?usage: dev-postgres.sh stop URL}")
    run "$BIN/pg_ctl" -D "$dir/data" -m fast -w stop >/dev/null || true
    rm -rf "$dir"
    ;;
restart)
    dir=$(dir_of "${2:?usage: dev-postgres.sh restart URL}")
    run "$BIN/pg_ctl" -D "$dir/data" -l "$dir/log" -m fast -w restart >/dev/null
    ;;
down)
    dir=$(dir_of "${2:?usage: dev-postgres.sh down URL}")
    run "$BIN/pg_ctl" -D "$dir/data" -m fast -w stop >/dev/null
    ;;
up)
    dir=$(dir_of "${2:?usage: dev-postgres.sh up URL}")
    port=${dir##*-}
    run "$BIN/pg_ctl" -D "$dir/data" -l "$dir/log" -w \
        -o "-p $port -k $dir -c listen_addresses=127.0.0.1 -c fsync=on" start >/dev/null
    ;;
*)
    echo "usage: dev-postgres.sh [start | stop URL | restart URL | down URL | up URL]" >&2
    exit 2
    ;;
esac
