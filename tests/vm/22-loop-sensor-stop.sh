#!/bin/sh
# vm-timeout: 120
# Sensor frames stop mid-run: ehs-plant --lockstep --drop-sensors-after 0.5 (simulated time)
# against ehsd in sensor pacing over vcan0. With no complete sensor set within
# sensor_timeout_ms the loop must latch a fault, send the safe setpoint (enable off, mode Safe)
# and keep sending it; the plant's valve then sits at its fail-safe position.
# Why lockstep: under TCG the real-time pairing (timer + free-running/SYNC plant) misses 1 kHz
# periods in bursts of several ms, which trips the stale and pressure guards before the drop
# (docs/control.md, "Sampling jitter"); the exact "safe setpoint in the (N+1)th period without a
# frame" rule is asserted deterministically on the host (tests/daemon_sim.rs, sim bus).
set -eu

ehsd_vcan_config ehsd.toml <<'TOML'
[loop]
pacing = "sensor"
send_sync = true
sensor_timeout_ms = 200.0
TOML

candump -L "$CAN_IF,201:7FF" >valve.log 2>&1 &
dump=$!
taskset -c 0 "$BIN/ehsd" --config ehsd.toml --status-json ehsd.json >ehsd.out 2>ehsd.log &
ehsd=$!
sleep 1
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --lockstep --start-on-sync --drop-sensors-after 0.5 \
    --duration 4 --status-json plant.json >plant.log 2>&1 || fail "ehs-plant exit $?"
kill -TERM $ehsd
rc=0
wait $ehsd || rc=$?
kill $dump 2>/dev/null || true
cp ehsd.json ehsd.log plant.json plant.log valve.log "$OUT/"
cat ehsd.json
[ $rc -eq 3 ] || fail "ehsd exit $rc, expected 3 (stopped with a latched fault)"
[ "$(jget fault ehsd.json)" = sensor_timeout ] || fail "fault $(jget fault ehsd.json), expected sensor_timeout"
[ "$(jget enable ehsd.json)" = false ] || fail "last setpoint still enabled"
steps=$(jget lockstep_steps plant.json)
[ "$steps" -ge 490 ] || fail "the loop ran only $steps steps before the drop"
src=$(jget command_source plant.json)
case $src in safe_mode | disabled | watchdog) ;; *) fail "plant's valve ends on '$src'" ;; esac
last=$(tail -n 1 valve.log | awk '{ print $3 }')
data=${last#*#}
[ "$(echo "$data" | cut -c9-10)" = 04 ] || fail "last setpoint on the bus $last is not the safe one"
echo "sensors stopped after $steps steps: sensor_timeout latched, safe setpoint on the bus, plant valve $src"
