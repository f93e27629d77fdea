#!/bin/sh
# vm-timeout: 120
# kill -9 of ehsd mid-run: nobody sends setpoints any more, so the plant's valve watchdog (like a
# real valve amplifier's) must put the spool to its fail-safe position within --watchdog-ms.
set -eu

ehsd_vcan_config ehsd.toml <<'TOML'
[loop]
pacing = "sensor"
send_sync = true
sensor_timeout_ms = 1000.0
TOML

taskset -c 0 "$BIN/ehsd" --config ehsd.toml >ehsd.out 2>ehsd.log &
ehsd=$!
sleep 1
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --sync --watchdog-ms 50 --duration 5 \
    --status-json plant.json >plant.log 2>&1 &
plant=$!
sleep 2
kill -9 $ehsd
wait $ehsd 2>/dev/null || true
wait $plant || fail "ehs-plant exit $?"
cp ehsd.log plant.json plant.log "$OUT/"
cat plant.json
[ "$(jget setpoints_accepted plant.json)" -gt 50 ] || fail "the loop never ran"
[ "$(jget watchdog_tripped plant.json)" = true ] || fail "watchdog did not trip after kill -9"
[ "$(jget command_source plant.json)" = watchdog ] || fail "command source is not the watchdog"
awk -v u="$(jget applied_command_v plant.json)" 'BEGIN { exit !(u == 0) }' || fail "valve not at fail-safe"
grep -q watchdog_tripped plant.log || fail "no watchdog line on stderr"
echo "kill -9 of ehsd: plant watchdog went fail-safe"
