# Sourced by the guest /init into every scenario's shell, before the scenario itself.
#
# Why it exists: Debian's busybox-static ash runs its own applets in preference to PATH
# (FEATURE_SH_STANDALONE), so a bare `ip` would be busybox's ip, which lacks -d, -s, -j and
# `ip -details link show`. This function makes `ip` mean iproute2 in scenarios. A nested
# `sh -c '...'` does not inherit functions: call /usr/sbin/ip there.
ip() { /usr/sbin/ip "$@"; }

# fail MSG...: print to stderr and end the scenario with status 1.
fail() {
    echo "FAIL: $*" >&2
    exit 1
}

# wait_until SECS CMD [ARG...]: run CMD every 0.1 s until it succeeds; status 1 after SECS.
wait_until() {
    _wu_n=$(($1 * 10))
    shift
    while ! "$@" >/dev/null 2>&1; do
        _wu_n=$((_wu_n - 1))
        [ $_wu_n -gt 0 ] || return 1
        sleep 0.1
    done
}

# jget KEY FILE: the first scalar value of "KEY" in a JSON file (one line or pretty-printed),
# quotes removed. Enough for the status files of ehsd and ehs-plant.
jget() { grep -o "\"$1\": *[^,}]*" "$2" | head -n1 | sed 's/^[^:]*: *//; s/"//g'; }

# ehsd_vcan_config FILE: an ehsd config on $CAN_IF (vCPU 0), auto-enabled as on an unattended
# test bench (safety.start_enabled = true), then the scenario's own sections from standard input.
ehsd_vcan_config() {
    {
        printf '[bus]\nkind = "can"\ninterface = "%s"\n[rt]\ncpus = [0]\n' "$CAN_IF"
        printf '[safety]\nstart_enabled = true\n'
        cat
    } >"$1"
}
