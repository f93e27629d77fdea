#!/bin/sh
# vm-timeout: 150
# Bad frames injected with cansend into a running closed loop (ehsd sensor-paced against
# ehs-plant --lockstep over vcan0): a position frame with the wrong DLC, one with a bad CRC and a
# cangen flood of foreign ids. Each is rejected and counted by kind, and the loop goes on
# without a fault. Then, once the plant has stopped, the last position frame is replayed: its
# alive counter is the one ehsd saw last, so it must be rejected as a repeated (stale) counter.
# (A replay while frames are still flowing would carry an older counter, which the codec counts
# as a skip and accepts as fresh data: the alive counter cannot tell such a replay from loss.)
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

candump -L "$CAN_IF,181:7FF" >pos.log 2>&1 &
dump=$!
taskset -c 0 "$BIN/ehsd" --config ehsd.toml --status-json ehsd.json >ehsd.out 2>ehsd.log &
ehsd=$!
sleep 1
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --lockstep --start-on-sync --duration 6 \
    --status-json plant.json >plant.log 2>&1 &
plant=$!
sleep 1.5
# The newest genuine position frame (8 data bytes = 16 hex digits after the '#').
genuine() { awk 'length($3) == 20 { f = $3 } END { print f }' pos.log; }
last=$(genuine)
[ -n "$last" ] || fail "no position frames on the bus"
cansend "$CAN_IF" 181#00112233            # wrong DLC (4, not 8)
data=${last#*#}
flipped="${data%??}$(printf '%02X' $(( (0x${data#??????????????} + 1) % 256 )))"
cansend "$CAN_IF" "181#$flipped"          # same frame, CRC byte changed: bad CRC
cangen "$CAN_IF" -I 555 -L 8 -g 0 -n 2000 # flood of a foreign id
wait $plant || fail "ehs-plant exit $?"
kill $dump 2>/dev/null || true            # candump writes its file buffered: flush it now
wait $dump 2>/dev/null || true
replay=$(awk -v bad="181#$flipped" 'length($3) == 20 && $3 != bad { f = $3 } END { print f }' pos.log)
cansend "$CAN_IF" "$replay"               # replay of the last genuine one: repeated counter
sleep 0.1
kill -TERM $ehsd
rc=0
wait $ehsd || rc=$?
cp ehsd.json ehsd.log plant.json plant.log "$OUT/"
cat ehsd.json
[ $rc -eq 0 ] || [ $rc -eq 3 ] || fail "ehsd exit $rc"
[ "$(jget wrong_dlc ehsd.json)" -ge 1 ] || fail "wrong DLC not counted"
[ "$(jget bad_crc ehsd.json)" -ge 1 ] || fail "bad CRC not counted"
[ "$(jget repeated_counter ehsd.json)" -ge 1 ] || fail "replayed frame not rejected as a repeated counter"
[ "$(jget fault_cycle ehsd.json)" = null ] || [ "$(jget fault ehsd.json)" = sensor_timeout ] ||
    fail "loop faulted: $(jget fault ehsd.json)"
n=$(jget lockstep_steps plant.json)
[ "$n" -ge 300 ] || fail "loop stalled: $n steps"
echo "bad frames rejected and counted; loop went on for $n steps"
