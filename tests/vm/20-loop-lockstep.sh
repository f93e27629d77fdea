#!/bin/sh
# vm-timeout: 180
# Closed loop over the real vcan0 in lockstep: ehsd (sensor pacing, SYNC) against ehs-plant
# --lockstep --start-on-sync on the paper's low demand, nominal plant, x1(0) = 20 mm. The plant
# advances 1 ms per setpoint, so the loop must reproduce the offline simulator exactly: after N
# steps the plant's x1 equals ehs-sim's x1 at t = N ms to within 1 nm (same code,
# same arithmetic: in practice every digit agrees). A candump -L log of the
# run goes to $OUT for the host-side DBC check (tools/decode-candump).
set -eu

ehsd_vcan_config ehsd.toml <<'TOML'
[loop]
pacing = "sensor"
send_sync = true
sensor_timeout_ms = 1000.0
[reference]
kind = "paper_low"
blend_s = 0.0
TOML
: >sim.toml   # empty scenario = the paper's PPC, low demand, nominal plant, x1(0) = 20 mm

candump -L "$CAN_IF" >candump.log 2>&1 &
dump=$!
sleep 0.5
"$BIN/ehsd" --check-config ehsd.toml >check-config.txt || fail "ehsd --check-config"
taskset -c 0 "$BIN/ehsd" --config ehsd.toml --status-json ehsd.json >ehsd.out 2>ehsd.log &
ehsd=$!
sleep 1
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --lockstep --start-on-sync --duration 6 \
    --status-json plant.json >plant.log 2>&1 || fail "ehs-plant exit $?"
kill -TERM $ehsd
rc=0
wait $ehsd || rc=$?
sleep 0.3
kill $dump
wait $dump 2>/dev/null || true
cp ehsd.toml ehsd.json ehsd.log plant.json plant.log candump.log "$OUT/"
[ $rc -eq 0 ] || [ $rc -eq 3 ] || fail "ehsd exit $rc"   # 3: sensor timeout after the plant stopped

n=$(jget lockstep_steps plant.json)
x1=$(jget x1_m plant.json)
[ "$n" -ge 300 ] || fail "only $n lockstep steps"
dur=$(awk -v n="$n" 'BEGIN { printf "%.3f", (n + 2) / 1000 }')
"$BIN/ehs-sim" run --scenario sim.toml --duration "$dur" --csv sim.csv >sim.txt
# CSV data row k (file line k + 2) holds x1 at t = k ms, before step k: after N steps it is row N.
x1_sim=$(awk -F, -v n="$n" 'NR == n + 2 { print $3 }' sim.csv)
cp sim.txt "$OUT/"
echo "lockstep steps $n (setpoints before the starting SYNC, ignored: $(jget setpoints_before_start plant.json)): plant x1 $x1 m, ehs-sim x1 $x1_sim m"
awk -v a="$x1" -v b="$x1_sim" 'BEGIN { d = a - b; if (d < 0) d = -d; exit !(d < 1e-9) }' ||
    fail "lockstep x1 $x1 differs from ehs-sim $x1_sim by 1 nm or more"
case "$(jget state ehsd.json)" in fault | enabled) ;; *) fail "ehsd state $(jget state ehsd.json)" ;; esac
[ "$(jget bad_crc ehsd.json)" = 0 ] || fail "CRC rejects in a clean run"
echo "lockstep over vcan0 matches ehs-sim to < 1 nm after $n steps"
