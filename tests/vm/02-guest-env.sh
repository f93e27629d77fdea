#!/bin/sh
# The environment promised to scenarios in docs/vm-harness.md: if this fails, the harness broke
# its contract, not the project.
set -eu

[ "$(pwd)" = "/tmp/$NAME" ] || fail "cwd is $(pwd)"
[ -d "$OUT" ] && [ -w "$OUT" ] || fail "OUT=$OUT not writable"
[ "$BIN" = /usr/bin ] || fail "BIN=$BIN"
[ "$CAN_IF" = vcan0 ] || fail "CAN_IF=$CAN_IF"

# iceoryx2 needs tmpfs on both.
for m in /dev/shm /tmp; do
    awk -v m=$m '$2 == m && $3 == "tmpfs" { ok = 1 } END { exit !ok }' /proc/mounts || fail "$m is not tmpfs"
done

# `ip` is iproute2 (busybox ip has no -details).
ip -details link show "$CAN_IF" | grep -q 'vcan' || fail "ip is not iproute2"

# Real-time scheduling and pinning work (root in the guest, RT kernel).
grep -q PREEMPT_RT /proc/version || uname -v | grep -q 'PREEMPT_RT' || fail "kernel is not PREEMPT_RT: $(uname -v)"
chrt -f 50 sh -c 'chrt -p $$' | tee "$OUT/chrt.txt" | grep -q 'SCHED_FIFO' || fail "no SCHED_FIFO"
taskset -c 1 sh -c 'grep Cpus_allowed_list /proc/self/status' | grep -q '1$' || fail "taskset"
[ "$NCPU" -ge 2 ] || fail "NCPU=$NCPU"

# Leftovers of earlier scenarios are gone.
[ -z "$(ls /dev/shm)" ] || fail "/dev/shm not clean: $(ls /dev/shm)"
echo "env ok: $(uname -r), $NCPU vCPU"
