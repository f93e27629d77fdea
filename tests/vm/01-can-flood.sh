#!/bin/sh
# cangen floods vcan0 for 2 s; candump in another process receives the frames. A behaviour check,
# not a rate check: TCG timing is emulated, so the only bound asserted is "a good many arrived".
set -eu

candump -L vcan0 >dump.log 2>&1 &
dump=$!
sleep 1

# -g 0: no gap, -p 10: poll (not fail) on ENOBUFS; fixed id 100, 8-byte incrementing payload.
timeout -s INT 2 cangen vcan0 -g 0 -p 10 -I 100 -L 8 -D i -v >gen.log 2>&1 || true
sleep 1
kill $dump
wait $dump 2>/dev/null || true

sent=$(grep -c 'vcan0' gen.log || true)
got=$(grep -c ' vcan0 100#' dump.log || true)
echo "sent=$sent received=$got" | tee "$OUT/counts.txt"
head -n 3 dump.log >"$OUT/dump-head.txt"

test "$got" -ge 100
# Every frame received was sent: no foreign traffic, no mangled frames.
test "$(grep -vc ' vcan0 100#' dump.log || true)" -eq 0
