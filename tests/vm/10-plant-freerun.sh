#!/bin/sh
# vm-timeout: 90
# ehs-plant free-running on vcan0: position and pressure frames at roughly 1 kHz (behaviour, not
# timing: more than 100 pairs/s under TCG), every frame valid with in-order counters; then the
# same with --corrupt-every 10: a tenth of the frames fail their CRC at a receiver.
set -eu

get() { awk -v k="$1" '$1 == k { print $2 }' "$2"; }
json_num() { sed -n "s/^ *\"$1\": *\([-0-9.e]*\),*$/\1/p" "$2" | head -n1; }

candump -L "$CAN_IF,181:7FF,182:7FF" >dump.log 2>&1 &
dump=$!
sleep 1
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --duration 2 --status-json status.json >plant.log 2>&1 \
    || fail "ehs-plant exit $?: $(tail -n 3 plant.log)"
sleep 1
kill $dump
wait $dump 2>/dev/null || true
"$BIN/ehs-plant" check-dump <dump.log >check.txt
cp plant.log status.json check.txt "$OUT/"
head -n 4 dump.log >"$OUT/dump-head.txt"
cat check.txt

pos=$(get accepted_SensorPosition check.txt)
pre=$(get accepted_SensorPressure check.txt)
sent=$(json_num position_frames_sent status.json)
echo "sent=$sent position=$pos pressure=$pre"
[ "$pos" -gt 200 ] || fail "only $pos position frames in 2 s"
[ "$pre" -gt 200 ] || fail "only $pre pressure frames in 2 s"
# Nearly every frame the plant sent arrived (candump may lose a few under TCG, never many).
[ $((pos * 10)) -ge $((sent * 9)) ] || fail "sent $sent, received $pos"
for r in bad_crc repeated_counter wrong_dlc out_of_range unknown_id; do
    [ "$(get reject_$r check.txt)" -eq 0 ] || fail "reject $r in a clean stream"
done
[ "$(get lost check.txt)" -le $((sent / 20)) ] || fail "counter gaps: $(get lost check.txt) lost"
# The piston starts at its initial 20 mm with the valve at the fail-safe centre, and only sinks
# (the spring against the cross-port leak, about 12 mm/s at first, 6 mm left after 2 s): the
# first frame within 1 mm of it (a start-up stall of the TCG guest is tens of ms of sinking; one
# of 0.13 mm was seen in CI, 2026-12-25), the last below the first and above the centre.
first=$(get first_position_m check.txt)
last=$(get last_position_m check.txt)
awk -v p="$first" 'BEGIN { exit !(p > 0.019 && p < 0.0201) }' || fail "first position $first"
awk -v p="$first" -v q="$last" 'BEGIN { exit !(q < p && q > 0) }' || fail "first position $first, last $last: not sinking"
grep -q '"watchdog_tripped": false' status.json || fail "watchdog tripped without setpoints"

# Corruption: every 10th sensor frame gets a bad CRC.
candump -L "$CAN_IF,181:7FF,182:7FF" >dump2.log 2>&1 &
dump=$!
sleep 1
taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --duration 1 --corrupt-every 10 --status-json status2.json \
    >plant2.log 2>&1 || fail "ehs-plant --corrupt-every exit $?"
sleep 1
kill $dump
wait $dump 2>/dev/null || true
"$BIN/ehs-plant" check-dump <dump2.log >check2.txt
cp plant2.log status2.json check2.txt "$OUT/"
frames=$(get frames check2.txt)
bad=$(get reject_bad_crc check2.txt)
corrupted=$(json_num corrupted_frames status2.json)
echo "corrupt: frames=$frames bad_crc=$bad plant_corrupted=$corrupted"
[ "$bad" -gt 0 ] || fail "no bad CRC seen"
# One in ten, give or take frames candump missed.
[ $((bad * 10)) -le $((frames + 20)) ] && [ $((bad * 10)) -ge $((frames - 40)) ] || fail "bad_crc $bad of $frames"
[ "$bad" -le "$corrupted" ] || fail "more bad CRCs than the plant corrupted"
echo "freerun ok"
