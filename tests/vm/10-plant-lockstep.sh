#!/bin/sh
# vm-timeout: 90
# Lockstep: the plant publishes y(t0) at start and one sensor pair per valid setpoint, so N
# setpoints give exactly N + 1 pairs and N ms of simulated time; a stale (repeated-counter)
# setpoint is rejected and advances nothing; SIGTERM ends it with exit 0. Then --start-on-sync:
# y(t0) waits for the first SYNC, later SYNCs change nothing.
set -eu

get() { awk -v k="$1" '$1 == k { print $2 }' "$2"; }
json_num() { sed -n "s/^ *\"$1\": *\([-0-9.e]*\),*$/\1/p" "$2" | head -n1; }

n=10
k=0
while [ $k -lt $n ]; do
    "$BIN/ehs-plant" encode-setpoint --command-v 20 --counter $k >>frames.txt
    k=$((k + 1))
done

candump -L "$CAN_IF,181:7FF,182:7FF" >dump.log 2>&1 &
dump=$!
sleep 1
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --lockstep --status-json status.json >plant.log 2>&1 &
plant=$!
wait_until 10 grep -q running plant.log || fail "plant did not start"
sleep 1
while read -r f; do
    cansend "$CAN_IF" "$f"
done <frames.txt
cansend "$CAN_IF" "$(tail -n 1 frames.txt)"   # the last one again: repeated counter
sleep 1
kill -TERM $plant
rc=0
wait $plant || rc=$?
sleep 0.5
kill $dump
wait $dump 2>/dev/null || true
"$BIN/ehs-plant" check-dump <dump.log >check.txt
cp plant.log status.json check.txt frames.txt dump.log "$OUT/"
cat check.txt
cat status.json
[ $rc -eq 0 ] || fail "ehs-plant exit $rc after SIGTERM"

[ "$(get accepted_SensorPosition check.txt)" -eq $((n + 1)) ] || fail "position pairs != N + 1"
[ "$(get accepted_SensorPressure check.txt)" -eq $((n + 1)) ] || fail "pressure pairs != N + 1"
[ "$(get frames check.txt)" -eq $((2 * n + 2)) ] || fail "extra frames on the bus"
[ "$(get reject_repeated_counter check.txt)" -eq 0 ] || fail "plant repeated a counter"
[ "$(json_num lockstep_steps status.json)" -eq $n ] || fail "lockstep_steps"
[ "$(json_num setpoints_accepted status.json)" -eq $n ] || fail "setpoints_accepted"
[ "$(json_num repeated_counter status.json)" -eq 1 ] || fail "the stale setpoint was not rejected"
t=$(json_num t_s status.json)
awk -v t="$t" -v n=$n 'BEGIN { d = t - n / 1000; exit !(d < 1e-9 && d > -1e-9) }' || fail "t_s=$t, expected $n ms"
[ "$(json_num watchdog_trips status.json)" -eq 0 ] || fail "watchdog active in lockstep"
first=$(get first_position_m check.txt)
awk -v p="$first" 'BEGIN { exit !(p > 0.0199 && p < 0.0201) }' || fail "y(t0) = $first"

# --start-on-sync: nothing until the first SYNC, which brings y(t0); later SYNCs change nothing.
candump -L "$CAN_IF,181:7FF,182:7FF" >dump2.log 2>&1 &
dump=$!
sleep 1
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --lockstep --start-on-sync --status-json status2.json \
    >plant2.log 2>&1 &
plant=$!
wait_until 10 grep -q running plant2.log || fail "plant did not start (start-on-sync)"
sleep 1
[ ! -s dump2.log ] || fail "y(t0) before the SYNC"
cansend "$CAN_IF" 080#
head -n 3 frames.txt | while read -r f; do
    cansend "$CAN_IF" 080#
    cansend "$CAN_IF" "$f"
done
sleep 1
kill -TERM $plant
wait $plant || fail "ehs-plant --start-on-sync exit $?"
sleep 0.5
kill $dump
wait $dump 2>/dev/null || true
"$BIN/ehs-plant" check-dump <dump2.log >check2.txt
cp plant2.log status2.json check2.txt "$OUT/"
[ "$(get accepted_SensorPosition check2.txt)" -eq 4 ] || fail "start-on-sync: position pairs != 3 + 1"
[ "$(get frames check2.txt)" -eq 8 ] || fail "start-on-sync: extra frames"
[ "$(json_num lockstep_steps status2.json)" -eq 3 ] || fail "start-on-sync: lockstep_steps"
echo "lockstep ok: $((n + 1)) pairs for $n setpoints; start-on-sync ok"
