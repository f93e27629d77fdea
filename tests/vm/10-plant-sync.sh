#!/bin/sh
# vm-timeout: 60
# --sync: no sensor frames until a SYNC (0x080) arrives, then exactly one pair per SYNC; the
# plant keeps running in real time in between.
set -eu

get() { awk -v k="$1" '$1 == k { print $2 }' "$2"; }
json_num() { sed -n "s/^ *\"$1\": *\([-0-9.e]*\),*$/\1/p" "$2" | head -n1; }

candump -L "$CAN_IF,181:7FF,182:7FF" >dump.log 2>&1 &
dump=$!
sleep 1
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --sync --duration 4 --status-json status.json >plant.log 2>&1 &
plant=$!
wait_until 10 grep -q running plant.log || fail "plant did not start"
sleep 1
[ ! -s dump.log ] || fail "sensor frames before any SYNC: $(head -n 2 dump.log)"
for k in 1 2 3 4 5; do
    cansend "$CAN_IF" 080#
done
rc=0
wait $plant || rc=$?
sleep 0.5
kill $dump
wait $dump 2>/dev/null || true
"$BIN/ehs-plant" check-dump <dump.log >check.txt
cp plant.log status.json check.txt dump.log "$OUT/"
cat check.txt
[ $rc -eq 0 ] || fail "ehs-plant exit $rc"
[ "$(get accepted_SensorPosition check.txt)" -eq 5 ] || fail "position frames != 5"
[ "$(get accepted_SensorPressure check.txt)" -eq 5 ] || fail "pressure frames != 5"
[ "$(get frames check.txt)" -eq 10 ] || fail "extra frames"
[ "$(json_num syncs_accepted status.json)" -eq 5 ] || fail "syncs_accepted"
t=$(json_num t_s status.json)
awk -v t="$t" 'BEGIN { exit !(t > 3.9 && t < 4.1) }' || fail "plant time $t s is not wall time"
echo "sync ok"
