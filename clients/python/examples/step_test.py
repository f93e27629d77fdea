#!/usr/bin/env python3
"""A step-response test through ehsd's commands: for each step height, load a step reference
that starts at the present demand, record the response from the cycle the daemon applied it in,
and print rise time (10-90 %) and overshoot of the measured position, next to the demand's own.

    python3 step_test.py --config out/run-sim-X/ehsd.toml --steps 0.01,-0.01 --csv steps.csv

The axis stays at the last step's position; load your reference again afterwards.
"""

import argparse
import csv
import sys

from ehsd_client import Axis, EhsdError


def crossing(t, y, level, rising):
    """First time y crosses `level` in the step's direction (linear between samples)."""
    for i in range(1, len(y)):
        a, b = y[i - 1], y[i]
        if (rising and a < level <= b) or (not rising and a > level >= b):
            return t[i - 1] + (t[i] - t[i - 1]) * (level - a) / (b - a)
    return None


def metrics(t, y, y0, h):
    """Rise time 10-90 % (s) and overshoot (% of the step) of `y` for a step y0 -> y0 + h."""
    up = h > 0
    t10 = crossing(t, y, y0 + 0.1 * h, up)
    t90 = crossing(t, y, y0 + 0.9 * h, up)
    peak = max(y) if up else min(y)
    overshoot = max(0.0, (peak - (y0 + h)) / h) * 100.0
    rise = t90 - t10 if t10 is not None and t90 is not None else float("nan")
    return rise, overshoot


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", help="the daemon's config file ([telemetry] instance and root_path)")
    ap.add_argument("--instance", help="instance (default: the config's, else axis1)")
    ap.add_argument("--root", help="iceoryx2 root (default: EHSD_IPC_ROOT, the config's root_path)")
    ap.add_argument("--steps", default="0.01,-0.01", help="step heights in m, comma-separated (default 0.01,-0.01)")
    ap.add_argument("--rise-s", type=float, default=0.05, help="rise time of the demand itself, s (default 0.05)")
    ap.add_argument("--record-s", type=float, default=1.5, help="how long to record each step, s (default 1.5)")
    ap.add_argument("--csv", help="write every recorded sample (step, t_s, yd_m, x1_meas_m, e_m, u_v) here")
    a = ap.parse_args()
    try:
        heights = [float(x) for x in a.steps.split(",")]
    except ValueError:
        ap.error(f"--steps {a.steps!r}: expected numbers in m, e.g. 0.01,-0.01")
    at_s = 0.2  # the step starts this long after the reference is loaded
    rows = []
    try:
        with Axis(a.instance, config=a.config, root=a.root) as ax:
            ax.wait_state("enabled", timeout_s=10)
            print(f"{'step':>10} {'demand rise':>12} {'x1 rise':>10} {'x1 overshoot':>13} {'final error':>12}")
            for k, h in enumerate(heights):
                y0 = next(iter(ax.telemetry(count=1))).yd_m
                r = ax.command(
                    reference={"kind": "step", "height_m": h, "at_s": at_s, "rise_s": a.rise_s, "offset_m": y0, "blend_s": 0.0},
                    check=True,
                )
                n = int((at_s + a.record_s) * 1000)
                f = ax.telemetry_frame(count=n, from_cycle=r.cycle, fields=["time_ns", "yd_m", "x1_meas_m", "e_m", "u_v"], output="lists")
                t = [(x - f["time_ns"][0]) * 1e-9 for x in f["time_ns"]]
                demand_rise, _ = metrics(t, f["yd_m"], y0, h)
                rise, overshoot = metrics(t, f["x1_meas_m"], y0, h)
                final = f["x1_meas_m"][-1] - (y0 + h)
                print(f"{h * 1e3:>7.2f} mm {demand_rise * 1e3:>9.1f} ms {rise * 1e3:>7.1f} ms {overshoot:>11.2f} % {final * 1e6:>9.2f} um")
                rows += [(k, ti, *vals) for ti, *vals in zip(t, f["yd_m"], f["x1_meas_m"], f["e_m"], f["u_v"])]
    except EhsdError as e:
        print(f"step_test: {e}", file=sys.stderr)
        return 1
    if a.csv:
        with open(a.csv, "w", newline="") as out:
            w = csv.writer(out)
            w.writerow(["step", "t_s", "yd_m", "x1_meas_m", "e_m", "u_v"])
            w.writerows(rows)
        print(f"{len(rows)} samples in {a.csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
