#!/bin/sh
# vcan0 is up, and a frame sent with cansend comes back, byte for byte, through candump -L.
set -eu

ip -d link show vcan0 | tee "$OUT/link.txt"
grep -q 'vcan' "$OUT/link.txt"
grep -q 'UP' "$OUT/link.txt"

candump -L vcan0 >dump.log 2>&1 &
dump=$!
sleep 1  # let candump bind before we send; vcan does not queue for late readers

cansend vcan0 123#DEADBEEF01020304
cansend vcan0 1ABCDEF0#C0FFEE          # extended id
sleep 1
kill $dump
wait $dump 2>/dev/null || true
cp dump.log "$OUT/"
cat dump.log

# candump -L: "(sec.usec) vcan0 123#DEADBEEF01020304"
grep -Eq '^\([0-9]+\.[0-9]{6}\) vcan0 123#DEADBEEF01020304$' dump.log
grep -Eq '^\([0-9]+\.[0-9]{6}\) vcan0 1ABCDEF0#C0FFEE$' dump.log
test "$(wc -l <dump.log)" -eq 2
