#!/bin/sh
# vm-timeout: 150
# ehsd hangs (SIGSTOP) in a closed loop on vcan0: ehs-supervisor sees the telemetry go stale,
# its Interlock request gets no answer within command_timeout_ms, and it writes the safe
# setpoint (enable 0, mode Safe) on CAN itself, continuing the valve alive counter. ehs-plant's
# watchdog is set to 2 s, so the valve must have been made safe by the supervisor's frames: no
# watchdog trip, the last accepted setpoint is the safe one, no frame rejected for its counter,
# and candump shows the first safe frame within the watchdog time after the last enabled one.
set -eu

ehsd_vcan_config ehsd.toml <<'TOML'
[loop]
pacing = "sensor"
send_sync = true
sensor_timeout_ms = 1000.0
[supervisor]
telemetry_timeout_ms = 200.0
command_timeout_ms = 200.0
TOML

candump -L "$CAN_IF,201:7FF" >valve.log 2>&1 &
dump=$!
taskset -c 0 "$BIN/ehsd" --config ehsd.toml >ehsd.out 2>ehsd.log &
ehsd=$!
sleep 1
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --sync --watchdog-ms 2000 --duration 9 \
    --status-json plant.json >plant.log 2>&1 &
plant=$!
taskset -c 1 "$BIN/ehs-supervisor" --config ehsd.toml >sup.out 2>sup.log &
sup=$!
wait_until 20 grep -q '"event":"telemetry"' sup.log || fail "the supervisor saw no telemetry"
sleep 2
kill -STOP $ehsd
echo "ehsd stopped"
wait_until 20 grep -q '"event":"fallback_on"' sup.log || fail "no CAN fallback after SIGSTOP"
rc=0
wait $plant || rc=$?
kill -TERM $sup
wait $sup || fail "ehs-supervisor exit $?"
kill -9 $ehsd
wait $ehsd 2>/dev/null || true
kill $dump 2>/dev/null || true # candump writes its file buffered: flush it now
wait $dump 2>/dev/null || true
cp ehsd.log plant.json plant.log sup.out sup.log valve.log "$OUT/"
cat plant.json
grep -v '"event":"request"\|"event":"timeout"' sup.log | tail -n 12
cat sup.out
[ $rc -eq 0 ] || fail "ehs-plant exit $rc"

[ "$(jget setpoints_accepted plant.json)" -gt 100 ] || fail "the loop never ran"
[ "$(jget watchdog_trips plant.json)" -eq 0 ] || fail "the plant's watchdog fired: the supervisor was too late"
[ "$(jget enable plant.json)" = false ] || fail "last setpoint is enabled"
[ "$(jget mode plant.json)" = Safe ] || fail "last setpoint mode is not Safe"
[ "$(jget repeated_counter plant.json)" -eq 0 ] || fail "setpoints rejected for a repeated alive counter"
# (keys of the event lines are in alphabetical order)
grep '"event":"trip"' sup.log | grep -q '"limit":"stale_telemetry"' || fail "no stale-telemetry trip"
grep '"event":"timeout"' sup.log | grep -q '"command":"interlock"' || fail "no interlock timeout"
sent=$(grep -o '"frames_sent":[0-9]*' sup.out | cut -d: -f2)
[ "${sent:-0}" -gt 50 ] || fail "supervisor sent only ${sent:-0} safe frames"

# candump -L: "(seconds) vcan0 201#DDDDDDDDDDDDDDDD"; data byte 4 is enable (bit 0) and mode
# (bits 1-2): 03 = enabled ClosedLoop (the daemon), 04 = disabled Safe (the supervisor).
gap=$(awk '{
    t = substr($1, 2, length($1) - 2); d = substr($3, 5); b = substr(d, 9, 2)
    if (b == "03") { last_on = t; first_safe = "" }
    else if (b == "04" && first_safe == "" && last_on != "") { first_safe = t; n = 0 }
    if (b == "04" && first_safe != "") n++
} END { if (first_safe == "") print "none"; else printf "%.3f %d\n", first_safe - last_on, n }' valve.log)
echo "last enabled setpoint -> first safe setpoint from the supervisor: ${gap% *} s, ${gap#* } safe frames"
[ "$gap" != none ] || fail "no safe setpoint after the last enabled one on the bus"
awk -v g="${gap% *}" 'BEGIN { exit !(g < 2.0) }' || fail "safe setpoint came ${gap% *} s after the last enabled one (watchdog 2 s)"
echo "SIGSTOP of ehsd: the supervisor put the valve safe over CAN"
