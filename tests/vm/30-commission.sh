#!/bin/sh
# vm-timeout: 600
# Commissioning over the real vcan0 (issue 10, docs/commissioning.md, the flow of
# tools/commission): a cylinder whose truth only ehs-plant knows — 3× the paper's mass, tight
# seals (C_tl ÷10), a 150 Hz servo valve and the paper's Section 4.2 deviations on top (β_e
# +50 %, C_d +10 %, ρ −10 %, C_tl +20 %, ...) —
# against an axis config that holds what a rig engineer types in (the paper's nominal [model]).
#   1. ehs-ident experiment: the axis config running the identification experiment;
#   2. ehsd + ehs-logger on vcan0 against ehs-plant --lockstep (ehsd sensor-paced with SYNC:
#      TCG cannot hold a free-running 1 kHz plant, docs/daemon.md), 15 s of plant time;
#   3. ehs-ident fits the log and writes [model]; the identified mass, β_e, flow gain and valve
#      frequency are checked against the truth (±20 %, ±30 %, ±10 %, ±25 %, issue 10's targets);
#   4. ehs-ident apply: the commissioned config (identified [model], design = "auto");
#      ehsd --check-config proves its margins;
#   5. validation: the commissioned ehsd tracks the paper's low demand for 20 s of plant time
#      over vcan0 with max |e| over the last 5 s <= 0.1 mm and no fault.
set -eu

# The truth: only ehs-plant reads it.
cat >truth.toml <<'TOML'
[plant]
m_kg = 5.1
ctl_m3ps_pa = 2.5e-12
valve_natural_hz = 150.0
valve_damping = 0.7
[uncertainty]
cd = 0.1
beta_e = 0.5
k = 0.5
b = 0.5
oil_density = -0.1
ctl = 0.2
TOML
# The same values as the checks below compare with (nominal·(1 + deviation)).
m_true=5.1 valve_true=150 beta_true=1.05e9

# The axis config: the paper's nominal [model] (the datasheet guess), held in place.
ehsd_vcan_config axis.toml <<'TOML'
[loop]
pacing = "sensor"
send_sync = true
sensor_timeout_ms = 1000.0
[reference]
kind = "hold_present"
TOML

# lockstep NAME CONFIG PLANT_SECONDS [log]: ehsd on CONFIG against ehs-plant --lockstep with the
# truth for PLANT_SECONDS of plant time (ehs-plant --plant-seconds), then SIGTERM: ehsd must exit
# 0 with no fault. With "log", ehs-logger records the run in NAME-log/.
lockstep() {
    _n=$1 _cfg=$2 _secs=$3
    _logger=
    if [ "${4:-}" = log ]; then
        taskset -c 1 "$BIN/ehs-logger" --config "$_cfg" --dir "$_n-log" 2>"$_n-logger.log" &
        _logger=$!
        sleep 0.5
    fi
    "$BIN/ehsd" --config "$_cfg" --status-json "$_n.json" >/dev/null 2>"$_n-ehsd.log" &
    _ehsd=$!
    sleep 1
    taskset -c 0 "$BIN/ehs-plant" --can "$CAN_IF" --lockstep --start-on-sync --scenario truth.toml \
        --plant-seconds "$_secs" --duration 240 --status-json "$_n-plant.json" >"$_n-plant.log" 2>&1 ||
        fail "$_n: ehs-plant exit $? ($(tail -n 2 "$_n-plant.log"))"
    kill -TERM $_ehsd
    _rc=0
    wait $_ehsd || _rc=$?
    if [ -n "$_logger" ]; then
        sleep 0.5
        kill -TERM $_logger
        wait $_logger || fail "$_n: ehs-logger exit $?"
    fi
    cp "$_cfg" "$_n.json" "$_n-ehsd.log" "$_n-plant.json" "$OUT/" 2>/dev/null || true
    _steps=$(jget lockstep_steps "$_n-plant.json")
    _want=$(awk -v s="$_secs" 'BEGIN { printf "%d", s * 1000 }')
    [ "$_steps" -ge "$_want" ] || fail "$_n: $_steps lockstep steps, $_want wanted"
    # The plant stops first: if the SIGTERM reaches ehsd later than sensor_timeout_ms (a slow
    # TCG guest), the loop latches sensor_timeout waiting for the frames after the last step.
    # That one, and only after the run's last step, is the end of the run, not a fault in it.
    if [ $_rc -ne 0 ]; then
        _fault=$(jget fault "$_n.json") _at=$(jget fault_cycle "$_n.json")
        [ $_rc -eq 3 ] && [ "$_fault" = sensor_timeout ] && [ "$_at" -gt "$_want" ] ||
            fail "$_n: ehsd exit $_rc, fault $_fault in cycle $_at ($(tail -n 2 "$_n-ehsd.log"))"
    fi
    echo "$_n: $_steps lockstep steps over vcan0, ehsd $(jget cycles "$_n.json") cycles, no fault before the plant stopped"
}

t0=$(date +%s)
# 1. The experiment config.
"$BIN/ehs-ident" experiment --config axis.toml >experiment.toml || fail "ehs-ident experiment"
"$BIN/ehsd" --check-config experiment.toml >/dev/null || fail "the experiment config is refused"

# 2. The identification run, logged: 3 s blend + 12 s of excitation.
lockstep experiment experiment.toml 15.5 log
mcap=$(ls experiment-log/*.mcap | head -n 1)
[ -s "$mcap" ] || fail "ehs-logger wrote no MCAP file"
t1=$(date +%s)

# 3. The fit.
taskset -c 1 "$BIN/ehs-ident" "$mcap" --config experiment.toml --out model.toml >ident.txt 2>ident.err ||
    fail "ehs-ident: $(cat ident.err)"
t2=$(date +%s)
cp model.toml ident.txt "$OUT/"
cat ident.txt
# tval KEY: the value of `KEY = number` in model.toml.
tval() { sed -n "s/^$1 *= *\([-0-9.eE+]*\).*/\1/p" model.toml | head -n1; }
m=$(tval m_kg) beta=$(tval beta_e_pa) fn=$(tval valve_natural_hz)
cd_=$(tval cd) w=$(tval w_m) ksv=$(tval ksv_mpv) rho=$(tval oil_density_kgpm3)
[ -n "$m" ] && [ -n "$beta" ] && [ -n "$fn" ] && [ -n "$cd_" ] || fail "model.toml lacks a fitted key: $(cat model.toml)"
# within NAME VALUE TRUTH PCT: |VALUE/TRUTH - 1| <= PCT %.
within() {
    awk -v v="$2" -v t="$3" -v p="$4" -v n="$1" 'BEGIN {
        d = 100 * (v / t - 1); printf "  %-10s identified %.4g, truth %.4g: %+.1f %% (limit %d %%)\n", n, v, t, d, p
        exit !(d <= p && d >= -p) }' || fail "$1 off by more than $4 %"
}
# The flow gain C_d·w·K_sv/√ρ (the truth: nominal C_d·1.1, w, K_sv and ρ·0.9). Busybox awk has
# no sqrt ("Math support is not compiled in"): Newton's iteration, 40 steps from ρ itself.
flow_gain() { awk -v c="$1" -v w="$2" -v k="$3" -v r="$4" 'BEGIN {
    y = r; for (i = 0; i < 40; i++) y = (y + r / y) / 2; printf "%.6e", c * w * k / y }'; }
kq=$(flow_gain "$cd_" "$w" "$ksv" "$rho")
kq_true=$(flow_gain 0.682 0.024 4.9e-6 765)
echo "identified against the truth:"
within mass "$m" "$m_true" 20
within beta_e "$beta" "$beta_true" 30
within flow_gain "$kq" "$kq_true" 10
within valve_hz "$fn" "$valve_true" 25

# 4. Design on the identified model, proven by --check-config.
"$BIN/ehs-ident" apply --config axis.toml --model model.toml >commissioned.toml 2>apply.err ||
    fail "ehs-ident apply: $(cat apply.err)"
"$BIN/ehsd" --check-config commissioned.toml >check-config.txt 2>&1 ||
    fail "the commissioned config is refused: $(tail -n 3 check-config.txt)"
grep -q 'design = "auto"' commissioned.toml || fail "the commissioned config does not design its gains"
cp commissioned.toml check-config.txt "$OUT/"

# 5. Validation: the commissioned config, the paper's low demand, 20 s of plant time.
awk 'BEGIN { skip = 0 } /^\[/ { skip = ($0 ~ /^\[reference/) } !skip' commissioned.toml >validate.toml
printf '\n[reference]\nkind = "paper_low"\n' >>validate.toml
lockstep validate validate.toml 20
t3=$(date +%s)
max5=$(jget max_abs_last_5s_m validate.json)
awk -v e="$max5" 'BEGIN { exit !(e <= 1e-4) }' ||
    fail "validation: max |e| over the last 5 s $max5 m > 0.1 mm"
echo "validation over vcan0: max |e| last 5 s $(awk -v e="$max5" 'BEGIN { printf "%.4f", e * 1e3 }') mm, no fault"
echo "wall time: experiment $((t1 - t0)) s, fit $((t2 - t1)) s, validation $((t3 - t2)) s (TCG)"
