#!/bin/sh
# vm-timeout: 150
# ehsd hangs (SIGSTOP) in a closed loop on vcan0 (against ehs-plant --lockstep): ehs-supervisor
# sees the telemetry go stale, its Interlock request gets no answer within command_timeout_ms,
# and it writes the safe setpoint (enable 0, mode Safe) on CAN itself, continuing the valve alive
# counter. Checks: no limit tripped before the stop, and the daemon's last frame was enabled; the plant's last accepted setpoint is
# the safe one and none was rejected for its counter; candump shows the first safe frame after
# the daemon's last enabled one no sooner than telemetry_timeout_ms (so it is the supervisor's
# reaction, not the daemon's own) and within 5 s, and no more safe frames than the supervisor
# says it sent.
set -eu

# On every exit: ehsd gets SIGKILL (a stopped process never acts on the SIGTERM of the
# harness's cleanup, which would wait for it forever) and the logs go to $OUT.
finish() {
    [ -z "${ehsd:-}" ] || kill -9 "$ehsd" 2>/dev/null || true
    cp ./*.log ./*.json ./*.out "$OUT/" 2>/dev/null || true
}
trap finish EXIT
trap 'exit 1' TERM INT

ehsd_vcan_config ehsd.toml <<'TOML'
[loop]
pacing = "sensor"
send_sync = true
sensor_timeout_ms = 1000.0
[supervisor]
telemetry_timeout_ms = 1000.0
command_timeout_ms = 500.0
[reference]
kind = "constant"
position_m = 0.02
# Only the stale-telemetry path interlocks here: under TCG the loop's tracking is erratic (up
# to tens of mm), and this scenario is about a hung daemon, not a limit.
[supervisor.tracking_error]
action = "indicate"
[supervisor.position]
action = "indicate"
[supervisor.pressure]
action = "indicate"
# Under TCG a cycle takes more than its millisecond, so most SYNC grid points are missed.
[supervisor.overrun_rate]
max_per_s = 1000.0
TOML

candump -L "$CAN_IF,201:7FF" >valve.log 2>&1 &
dump=$!
taskset -c 1 "$BIN/ehs-supervisor" --config ehsd.toml >sup.out 2>sup.log &
sup=$!
# The process on vCPU 1, the loop thread on vCPU 0 ([rt] cpus = [0]): the telemetry publisher
# and the command server stay on vCPU 1 (on vCPU 0 with the FIFO loop and plant they starve
# under TCG, and telemetry arrives in bursts seconds late).
taskset -c 1 "$BIN/ehsd" --config ehsd.toml >ehsd.out 2>ehsd.log &
ehsd=$!
sleep 1
# Lockstep: the plant advances one period per setpoint, so TCG's erratic timing cannot upset
# the loop before the stop (a real-time plant under TCG can trip the daemon's protective limits,
# see 21-loop-realtime). A lockstep plant has no watchdog: every safe frame counts as a setpoint.
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --lockstep --start-on-sync --status-json plant.json \
    >plant.log 2>&1 &
plant=$!
wait_until 30 grep -q '"event":"telemetry"' sup.log || fail "the supervisor saw no telemetry"
sleep 2
grep -q '"event":"trip"' sup.log && fail "a limit tripped before the stop: $(grep '"event":"trip"' sup.log | head -n 1)"
kill -STOP $ehsd
echo "ehsd stopped"
# Stale after 1 s, the interlock unanswered 0.5 s later, then 100 Hz safe frames.
sleep 4
# Bounded waits from here: a guard kills whatever is left after 20 s.
(sleep 20; echo "guard: killing leftovers" >&2; kill -9 $plant $sup $ehsd 2>/dev/null) &
guard=$!
echo "stopping the plant"
kill -TERM $plant
rc=0
wait $plant || rc=$?
echo "stopping the supervisor"
kill -TERM $sup
wait $sup || fail "ehs-supervisor exit $?"
kill $guard 2>/dev/null || true
kill -9 $ehsd
wait $ehsd 2>/dev/null || true
kill $dump 2>/dev/null || true # candump writes its file buffered: flush it now
wait $dump 2>/dev/null || true
cat plant.json
grep -v '"event":"request"\|"event":"timeout"' sup.log | tail -n 12
cat sup.out
[ $rc -eq 0 ] || fail "ehs-plant exit $rc"

[ "$(jget setpoints_accepted plant.json)" -gt 100 ] || fail "the loop never ran"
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
# Not before telemetry_timeout_ms (else it was not the supervisor's reaction to the stop), and
# within 5 s (a valve amplifier's watchdog is typically tens of ms: the supervisor is the
# second line, after the amplifier's own watchdog, for a daemon that hangs).
awk -v g="${gap% *}" 'BEGIN { exit !(g >= 1.0 && g < 5.0) }' ||
    fail "first safe setpoint ${gap% *} s after the last enabled one: expected 1 to 5 s"
n=$(jget setpoints_accepted plant.json)
echo "plant: $n setpoints accepted, the last one safe; supervisor frames sent: $sent"
[ "${gap#* }" -le "$sent" ] || fail "${gap#* } safe frames but the supervisor sent only $sent"
echo "SIGSTOP of ehsd: the supervisor put the valve safe over CAN"
