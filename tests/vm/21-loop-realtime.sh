#!/bin/sh
# vm-timeout: 120
# The real-time loop over vcan0: ehsd on its 1 kHz timer (SCHED_FIFO, SYNC at each cycle start)
# against ehs-plant sampling on SYNC and integrating in real time, both on vCPU 0. Under TCG the
# timing is emulated and erratic (platform notes), so this asserts behaviour, not timing: the
# loop starts, enables, runs, and on SIGTERM the last setpoint on the bus is the safe one
# (enable off, mode Safe), which the plant applies. If TCG's multi-millisecond gaps make the
# plant's sample instants jitter enough for a protective trip (docs/control.md, "Sampling
# jitter"), the trip must be a latched fault with the safe setpoint — never a runaway.
set -eu

ehsd_vcan_config ehsd.toml <<'TOML'
[loop]
pacing = "timer"
send_sync = true
TOML

candump -L "$CAN_IF,201:7FF" >valve.log 2>&1 &
dump=$!
taskset -c 0 "$BIN/ehsd" --config ehsd.toml --status-json ehsd.json >ehsd.out 2>ehsd.log &
ehsd=$!
# Under TCG ehsd's start-up (config checks, iceoryx2 services) takes seconds, and more on a busy
# host: the 3 s below are 3 s of the running loop, not of its start-up.
wait_until 60 grep -q 'loop: ' ehsd.log || fail "ehsd's loop did not start: $(cat ehsd.log)"
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --sync --watchdog-ms 200 --status-json plant.json \
    >plant.log 2>&1 &
plant=$!
sleep 3
kill -TERM $ehsd
rc=0
wait $ehsd || rc=$?
sleep 0.5
kill -TERM $plant
wait $plant || fail "ehs-plant exit $?"
kill $dump 2>/dev/null || true
cp ehsd.json ehsd.log plant.json plant.log valve.log "$OUT/"
cat ehsd.json
[ $rc -eq 0 ] || [ $rc -eq 3 ] || fail "ehsd exit $rc"
[ "$(jget cycles ehsd.json)" -ge 500 ] || fail "only $(jget cycles ehsd.json) cycles"
[ "$(jget enabled_cycle ehsd.json)" != null ] || fail "never enabled"
[ "$(jget policy ehsd.json)" = fifo ] || fail "no SCHED_FIFO in the VM"
last=$(tail -n 1 valve.log | awk '{ print $3 }')
"$BIN/ehs-plant" check-dump <valve.log >check.txt || true
# The shutdown setpoint: byte 4 = enable bit 0 clear, mode (bits 1-2) = 2 (Safe) -> 0x04.
data=${last#*#}
byte4=$(echo "$data" | cut -c9-10)
[ "$byte4" = 04 ] || fail "last setpoint $last is not the safe one"
[ "$(jget exit_reason ehsd.json)" = signal ] || fail "exit reason $(jget exit_reason ehsd.json)"
src=$(jget command_source plant.json)
case $src in safe_mode | disabled | watchdog) ;; *) fail "plant's valve ends on '$src'" ;; esac
echo "real-time loop: $(jget cycles ehsd.json) cycles, fault $(jget fault ehsd.json), safe setpoint last on the bus"
