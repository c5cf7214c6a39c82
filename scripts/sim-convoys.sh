#!/usr/bin/env bash
# `convoy sim serve --convoys 5` with a `convoy server` and 20 separately started `convoy agent`s:
# five runs started at once on five lanes, watched until none is running; a sixth run needing a
# robot of the first is tried (the server refuses it naming that run). Prints the outcome and
# the contacts the simulator logged. Everything it made stays in the printed directory.
set -u
cd "$(dirname "$0")/.."
cargo build --release --quiet
C=$PWD/target/release/convoy
W=$(mktemp -d); rm -rf $W; mkdir -p $W/tok
export CONVOY_TOKEN=lanes-operator-token-1234
PORT=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'); A=127.0.0.1:$PORT
$C server --bind $A --data $W/data > $W/server.out 2> $W/server.err &
SP=$!
$C sim serve --convoys 5 --json --time-scale 1 > $W/eps.json 2> $W/sim.err &
SIMP=$!
for i in $(seq 1 100); do [ "$(wc -l < $W/eps.json)" -ge 20 ] && break; sleep 0.2; done
python3 - $W <<'PY'
import json,sys; w=sys.argv[1]
eps=[json.loads(l) for l in open(f"{w}/eps.json")]
open(f"{w}/robots","w").write("\n".join(f"{e['robot']} {e['convoy']} {e['lidar']} {e['mrc']}" for e in eps)+"\n")
PY
AP=()
prev=-1
while read -r robot convoy lidar mrc; do
  $C server token add $robot --agent $robot --data $W/data > $W/tok/$robot 2>/dev/null
  role=follower; [ "$convoy" != "$prev" ] && role=leader; prev=$convoy
  $C agent --robot $robot --role $role --lidar $lidar --mrc $mrc --server ws://$A --token-file $W/tok/$robot --spool-dir $W/spool/$robot > $W/agent-$robot.log 2>&1 &
  AP+=($!)
  echo "$robot $convoy $role" >> $W/roles
done < $W/robots
T=$CONVOY_TOKEN
for i in $(seq 1 100); do n=$(curl -s -H "Authorization: Bearer $T" http://$A/api/robots | python3 -c "import json,sys; print(sum(1 for r in json.load(sys.stdin) if r.get('online')))"); [ "$n" -ge 20 ] && break; sleep 0.3; done
echo "online: $n"
IDS=()
for c in 0 1 2 3 4; do
  order=$(awk -v c=$c '$2==c {print "\""$1"\""}' $W/roles | paste -sd,)
  id=$(curl -s -X POST -H "Authorization: Bearer $T" -H 'content-type: application/json' -d "{\"order\":[$order],\"route\":\"thesis\",\"preset\":\"v2\"}" http://$A/api/runs | python3 -c "import json,sys; print(json.load(sys.stdin)['id'])")
  IDS+=($id)
done
for id in "${IDS[@]}"; do curl -s -X POST -H "Authorization: Bearer $T" http://$A/api/runs/$id/start; echo; done
first=$(awk '$2==0 {print "\""$1"\""}' $W/roles | sed -n 2p)
six=$(curl -s -X POST -H "Authorization: Bearer $T" -H 'content-type: application/json' -d "{\"order\":[$first,\"smr1\"],\"route\":\"thesis\"}" http://$A/api/runs | python3 -c "import json,sys; print(json.load(sys.stdin)['id'])")
echo "sixth: $(curl -s -X POST -H "Authorization: Bearer $T" http://$A/api/runs/$six/start)"
for i in $(seq 1 60); do
  S=$(curl -s -H "Authorization: Bearer $T" http://$A/api/runs | python3 -c "import json,sys; r=json.load(sys.stdin); print(' '.join(x['id']+':'+x['state'] for x in r))")
  echo "$(date +%T) $S" >> $W/progress
  echo "$S" | tr ' ' '\n' | grep -q ":running" || break
  sleep 5
done
echo "final: $S"
echo "collisions logged: $(grep -c 'collision in the simulated hall' $W/sim.err)"
kill "${AP[@]}" 2>/dev/null; sleep 1; kill $SIMP $SP 2>/dev/null
echo "files: $W"
