"""The daemon's last status sample, published as it stops, holds its final counts: each field
equals its JSON summary's (stdout / --status-json)."""

from conftest import Daemon
from ehsd_client import Axis
from ehsd_client import _layout as L

NO_CYCLE = 2**64 - 1


def test_the_last_status_sample_is_the_json_summary(tmp_path):
    d = Daemon(tmp_path, seconds=3)
    try:
        with Axis(config=d.config, wait_s=20) as ax:
            ax.wait_state("enabled", 10)
            ax.command("hold", check=True)
            ax.command("controller ppc")  # refused by the server: not counted by the loop
            ax.command("release", check=True)
            assert d.wait(30) == 0
            last = ax.statuses()[-1]
    finally:
        d.stop()
    j = d.json_summary()
    c = j["counters"]
    fault_bit = {n: b for b, n in L.FAULT_BITS.items()}
    want = {
        "cycle": j["cycles"],
        "overruns": j["overruns"],
        "missed_cycles": j["missed_cycles"],
        "long_cycles": j["long_cycles"],
        "enabled_cycles": c["enabled_cycles"],
        "saturated_cycles": c["saturated_cycles"],
        "envelope_violations": c["envelope_violations"],
        "held_sample_cycles": c["held_sample_cycles"],
        "sensor_timeouts": c["sensor_timeouts"],
        "frames_accepted_position": j["frames_accepted_position"],
        "frames_accepted_pressure": j["frames_accepted_pressure"],
        "frames_lost": j["frames_lost"],
        "rx_budget_exhausted": j["rx_budget_exhausted"],
        "tx_sent": j["tx"]["sent"],
        "tx_dropped": j["tx"]["dropped"],
        "tx_link_down": j["tx"]["link_down"],
        "commands_applied": j["commands_applied"],
        "commands_rejected": j["commands_rejected"],
        "fault_cycle": NO_CYCLE if j["fault_cycle"] is None else j["fault_cycle"],
        "fault_bits": 0 if j["fault"] is None else 1 << fault_bit[j["fault"]],
        "state": j["state"],
        "rt_fifo": j["rt"]["policy"] == "fifo",
        "rt_priority": j["rt"]["priority"],
        "rt_memory_locked": j["rt"]["memory_locked"],
        "rt_dma_latency_held": j["rt"]["cpu_dma_latency_held"],
        "bus": j["bus"]["kind"],
    }
    for kind, n in j["rejects"].items():
        want[f"rejects_{kind}"] = n
    for h in ("latency", "work"):
        for k in ("p50", "p99", "p999", "max"):
            want[f"{h}.{k}_ns"] = round(j[h][f"{k}_us"] * 1000)
        want[f"{h}.count"] = j[h]["count"]
    got = {k: getattr(last, k) for k in want if "." not in k}
    got |= {k: getattr(getattr(last, k.split(".")[0]), k.split(".")[1]) for k in want if "." in k}
    got["state"] = last.state_name
    got["bus"] = last.bus_name
    for k in ("rt_fifo", "rt_memory_locked", "rt_dma_latency_held"):
        got[k] = got[k] == 1
    assert got == want
    # The run did something worth comparing.
    assert want["cycle"] > 2500 and want["enabled_cycles"] > 1000 and want["commands_applied"] == 2
    assert last.uptime_ns > 2.9e9 and last.telemetry_published > 0
