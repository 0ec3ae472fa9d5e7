#!/usr/bin/env bash
# Zenoh's TLS link race (eclipse-zenoh/zenoh#2557): two `auditrl agent`s of
# a fleet closed by TLS each replay 722 samples as fast as they can; counts
# the runs in which an agent died. README, "A closed fleet", has the figures.
#
#   bash comms/scripts/tls_race.sh [RUNS]                 # as `agent` runs: SERIAL_LINK_IO
#   ZENOH_RUNTIME='(rx: (worker_threads: 2))' bash comms/scripts/tls_race.sh   # Zenoh's default threads
#
# Uses target/release/auditrl (cargo build --release first). Once a Zenoh
# release fixes the race, the second line gives 0 too, and
# fleet_tls::serialize_link_io can go.
set -u
runs=${1:-60}
top=$(cd "$(dirname "$0")/../.." && pwd)
bin=$top/target/release/auditrl
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
map=gen:40x40:uniform:open:obstacles=0:dirt=0.1:seed=1
export AUDITRL_LOG=${AUDITRL_LOG:-warn}
"$bin" fleet-certs --fleet race --members 0,1 --out "$dir/certs" > /dev/null
# Robot 0 the even cells of rows and columns 1-38, robot 1 the odd ones.
for r in 0 1; do
  for i in $(seq 1 38); do for j in $(seq 1 38); do
    [ $(((i + j) % 2)) -eq $r ] && echo "$i,$j,0.5"
  done; done > "$dir/robot$r.csv"
done
died=0
for i in $(seq 1 "$runs"); do
  p0=$((20000 + (2 * i) % 8000)); p1=$((p0 + 1))
  common=(agent --fleet race --map "$map" --linger 1 --interval-ms 0 --wait-members 2 --fleet-tls "$dir/certs")
  "$bin" "${common[@]}" --id 0 --listen "tls/127.0.0.1:$p0" --script "$dir/robot0.csv" > /dev/null 2> "$dir/log0" &
  a=$!
  "$bin" "${common[@]}" --id 1 --listen "tls/127.0.0.1:$p1" --connect "tls/127.0.0.1:$p0" --script "$dir/robot1.csv" > /dev/null 2> "$dir/log1"
  r1=$?
  wait $a
  r0=$?
  if [ $r0 -ne 0 ] || [ $r1 -ne 0 ]; then
    died=$((died + 1))
    echo "run $i: exit codes $r0 $r1: $(grep -h -m1 -E 'memory allocation|panicked|error' "$dir/log0" "$dir/log1" | head -1)"
  fi
done
echo "an agent died in $died of $runs runs (ZENOH_RUNTIME=${ZENOH_RUNTIME:-unset})"
