#!/bin/sh
# vm-timeout: 90
# The valve watchdog: a few enabled setpoints move the piston, then silence for more than
# --watchdog-ms trips it (stderr line, counter, status says watchdog_tripped, spool back to the
# fail-safe centre); a later enabled setpoint recovers and the next silence trips again.
# Under TCG one cansend takes longer than 20 ms, so every setpoint may trip on its own: the
# checks are "at least two trips", not an exact count. The piston starts at 0 (no spring force),
# because from 20 mm the spring pushes it back through the leakage with the valve centred.
set -eu

json_num() { sed -n "s/^ *\"$1\": *\([-0-9.e]*\),*$/\1/p" "$2" | head -n1; }

# Valid frames for cansend (counter 0..5; +50 V opens the valve about 3 %).
for k in 0 1 2 3 4 5; do
    eval "f$k=\$(\"\$BIN/ehs-plant\" encode-setpoint --command-v 50 --counter $k)"
done
echo "setpoint frames: $f0 $f1 $f2 ..."

taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --watchdog-ms 20 --initial-position-m 0 --duration 6 --status-json status.json \
    >plant.log 2>&1 &
plant=$!
wait_until 10 grep -q running plant.log || fail "plant did not start"
sleep 1
cansend "$CAN_IF" "$f0"
cansend "$CAN_IF" "$f1"
cansend "$CAN_IF" "$f2"
sleep 1
wait_until 5 grep -q 'watchdog_tripped' plant.log || fail "no watchdog line after silence"
cansend "$CAN_IF" "$f3"
cansend "$CAN_IF" "$f4"
cansend "$CAN_IF" "$f5"
sleep 1
rc=0
wait $plant || rc=$?
cp plant.log status.json "$OUT/"
cat plant.log
cat status.json
[ $rc -eq 0 ] || fail "ehs-plant exit $rc"

grep -q '"watchdog_tripped": true' status.json || fail "status does not say watchdog_tripped"
trips=$(json_num watchdog_trips status.json)
[ "$trips" -ge 2 ] || fail "watchdog_trips=$trips, expected >= 2 (trip, recover, trip)"
[ "$(grep -c 'watchdog_tripped:' plant.log)" -eq "$trips" ] || fail "one stderr line per trip"
[ "$(json_num setpoints_accepted status.json)" -eq 6 ] || fail "setpoints_accepted"
grep -q '"command_source": "watchdog"' status.json || fail "command source is not the watchdog"
u=$(json_num applied_command_v status.json)
awk -v u="$u" 'BEGIN { exit !(u == 0) }' || fail "applied command $u, expected fail-safe 0"
# 50 V (about 0.2 m/s) for at least 2 x 20 ms moved the piston out by millimetres; with the
# spool centred since, the spring has drawn it back only part of the way.
x1=$(json_num x1_m status.json)
awk -v x="$x1" 'BEGIN { exit !(x > 0.0005) }' || fail "piston did not move: x1=$x1"
echo "watchdog ok: trips=$trips x1=$x1"
