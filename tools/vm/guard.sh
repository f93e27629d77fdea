#!/bin/sh
# Guest-side guard for one scenario (started by tools/vm/init under `chrt -f 99`).
# Usage: guard.sh PGID TIMEOUT_S GRACE_S
#
# `timeout` sends one SIGTERM, which a scenario can outlive: a shell waiting on a child that
# ignores it, a SIGSTOPped process, or a SCHED_FIFO thread that spins and starves its vCPU. The
# last is why the guard runs at FIFO 99: on PREEMPT_RT the sleeps of SCHED_OTHER tasks expire in
# the softirq threads of their CPU, which such a spinner starves, so `timeout`'s own clock (and
# any SCHED_OTHER guard) can stop; a FIFO task's sleep expires in hard interrupt context.
#
# GRACE_S after the timeout it writes EHSD-VM-GUARD lines (the console and stdout): every thread
# that used CPU in the last second or belongs to the scenario's session (state, CPU, policy,
# priority, CPU ticks used in that second, kernel wait channel), then SIGCONTs and SIGKILLs the
# session and touches /tmp/guard-fired.
pgid=$1 t=$2 grace=$3
sleep $((t + grace))

# snapshot: one line "tid pgrp ticks" (utime + stime) per thread on the system.
snapshot() {
    for tk in /proc/[0-9]*/task/[0-9]*; do
        read -r st <"$tk/stat" 2>/dev/null || continue
        set -- ${st##*) }
        echo "${tk##*/} $3 $((${12} + ${13}))"
    done
}
before=$(snapshot)
sleep 1
: >/tmp/guard-fired
say() { echo "EHSD-VM-GUARD $*"; echo "EHSD-VM-GUARD $*" >/dev/console; }
say "session $pgid still running ${grace} s after its ${t} s timeout; threads busy in the last second or in the session:"
for tk in /proc/[0-9]*/task/[0-9]*; do
    read -r st <"$tk/stat" 2>/dev/null || continue
    c=${st#*(}
    c=${c%)*}
    set -- ${st##*) }
    tid=${tk##*/} now=$((${12} + ${13}))
    was=$(echo "$before" | awk -v t="$tid" '$1 == t { print $3; exit }')
    used=$((now - ${was:-$now}))
    [ "$used" -gt 0 ] || [ "$3" = "$pgid" ] || [ "$1" = R ] || continue
    say "  tid $tid ($c) pgrp $3 state $1 cpu ${37} policy ${39} rtprio ${38} ticks_last_s $used wchan $(cat "$tk/wchan" 2>/dev/null)"
done
kill -CONT -- "-$pgid" 2>/dev/null
kill -KILL -- "-$pgid" 2>/dev/null
