"""Against the real ehsd on its simulation bus: telemetry without a gap, the status, a client
written from docs/telemetry.md alone, the supervisor's heartbeat, and wrong layouts or
versions refused with a clear error."""

import ctypes
import os
import signal
import subprocess
import time

import iceoryx2 as iox2
import pytest

import docs_layout
from conftest import REPO, binary
from ehsd_client import (
    Axis,
    DaemonNotRunning,
    LayoutMismatch,
    NoAnswer,
    TelemetryGap,
    _ipc,
    request,
)
from ehsd_client import _layout as L


@pytest.fixture(scope="module")
def ax(daemon):
    with Axis(config=daemon.config, wait_s=20) as a:
        a.wait_state("enabled", 10)
        yield a


def test_the_instance_and_root_come_from_the_config(daemon, ax):
    assert (ax.instance, ax.root) == (daemon.instance, daemon.root)
    assert ax.services["telemetry"] == f"ehsd/{daemon.instance}/telemetry"


def test_telemetry_has_no_gap_for_five_seconds(ax):
    samples = list(ax.telemetry(seconds=5.2))  # on_gap="raise": a lost sample fails here
    cycles = [s.cycle for s in samples]
    assert all(b == a + 1 for a, b in zip(cycles, cycles[1:]))
    span_s = (samples[-1].time_ns - samples[0].time_ns) * 1e-9
    assert span_s >= 5.0, span_s
    assert all(s.version == L.SAMPLE_VERSION and s.state_name == "enabled" for s in samples)
    # e is the controller's error, from the estimated x1, with an envelope around zero.
    assert all(abs(s.e_m - (s.x1_m - s.yd_m)) < 1e-12 for s in samples)
    assert all(s.e_lo_m < 0.0 < s.e_hi_m for s in samples)


def test_from_cycle_reads_back_into_the_buffer_and_a_lost_sample_is_a_gap(ax):
    for newest in ax.telemetry():
        if newest.cycle >= 3000:  # more than the 2048 samples a subscriber buffers
            break
    back = list(ax.telemetry(count=500, from_cycle=newest.cycle - 1000))
    assert [s.cycle for s in back] == list(range(newest.cycle - 1000, newest.cycle - 500))
    # Older than the 2 s the subscriber buffers: the samples before it are lost.
    with pytest.raises(TelemetryGap) as e:
        next(iter(ax.telemetry(from_cycle=max(0, newest.cycle - 100_000))))
    assert "samples lost" in str(e.value)
    stream = ax.telemetry(count=3, from_cycle=max(0, newest.cycle - 100_000), on_gap="count")
    got = list(stream)
    assert len(got) == 3 and stream.gaps == 1 and stream.lost == got[0].cycle - max(0, newest.cycle - 100_000)


def test_telemetry_frame_columns(ax):
    cols = ax.telemetry_frame(0.5, fields=["cycle", "yd_m", "x1_meas_m", "state"], output="numpy")
    assert list(cols) == ["cycle", "yd_m", "x1_meas_m", "state"]
    assert len(cols["cycle"]) >= 400
    assert (cols["cycle"][1:] - cols["cycle"][:-1] == 1).all()
    assert (cols["state"] == 2).all()
    assert abs(cols["x1_meas_m"] - cols["yd_m"]).max() < 1e-3
    lists = ax.telemetry_frame(count=10, fields=["cycle"], output="lists")
    assert isinstance(lists["cycle"], list) and lists["cycle"][-1] - lists["cycle"][0] == 9
    auto = ax.telemetry_frame(count=5)
    try:
        import pandas  # noqa: F401

        assert list(auto.columns)[:2] == ["cycle", "period"] and len(auto) == 5
    except ImportError:
        assert len(auto["cycle"]) == 5
    with pytest.raises(ValueError, match="unknown fields \\['x9'\\]"):
        ax.telemetry_frame(count=1, fields=["x9"])


def test_status_is_the_loops(ax):
    a = ax.status(fresh=True)
    b = ax.status(fresh=True)
    assert b.cycle > a.cycle and b.uptime_ns > a.uptime_ns
    assert (b.version, b.bus_name, b.state_name, b.controller_name, b.faults) == (1, "sim", "enabled", "ppc", [])
    assert b.latency.count >= b.cycle - b.missed_cycles - 1 and b.latency.p50_ns <= b.latency.p99_ns <= b.latency.max_ns
    assert sum(b.work.log2) == b.work.count
    assert b.fault_cycle == 2**64 - 1
    assert b.frames_accepted_position >= b.cycle - 2


def test_a_client_written_from_the_docs_alone_decodes_every_payload(daemon, ax):
    """Plain iceoryx2 and the tables of docs/telemetry.md, nothing of ehsd_client but the
    node set-up the docs describe: the same values as the package reads."""
    docs = docs_layout.read(REPO)
    classes = {}
    cls = {n: docs_layout.ctypes_class(docs, n, classes) for n in docs}
    node = _ipc.node(daemon.root)
    svc = lambda s: iox2.ServiceName.new(f"ehsd/{daemon.instance}/{s}")  # noqa: E731
    tel = node.service_builder(svc("telemetry")).publish_subscribe(cls["TelemetrySample"]).open()
    sub = tel.subscriber_builder().create()
    # Telemetry: the docs' decoding of each sample equals the package's for the same cycles.
    ours = {s.cycle: s.as_dict() for s in ax.telemetry(count=300, from_cycle=next(iter(ax.telemetry(count=1))).cycle - 400)}
    theirs = {}
    deadline = time.monotonic() + 5
    while len(theirs) < 1000 and time.monotonic() < deadline:
        s = sub.receive()
        if s is None:
            time.sleep(0.001)
            continue
        raw = ctypes.string_at(s.payload_ptr, ctypes.sizeof(cls["TelemetrySample"]))
        s.delete()
        d = docs_layout.decode(docs, "TelemetrySample", raw)
        theirs[d["cycle"]] = {k: v for k, v in d.items() if not k.startswith("_")}
    common = set(ours) & set(theirs)
    assert len(common) >= 250, len(common)
    assert all(ours[c] == theirs[c] for c in common)
    sub.delete()
    # Status: the same samples read both ways.
    st = node.service_builder(svc("status")).publish_subscribe(cls["StatusSample"]).open()
    ssub = st.subscriber_builder().create()
    ax.statuses()
    time.sleep(0.35)
    theirs = {}
    while (s := ssub.receive()) is not None:
        d = docs_layout.decode(docs, "StatusSample", ctypes.string_at(s.payload_ptr, docs["StatusSample"]["size"]))
        s.delete()
        theirs[d["cycle"]] = {k: v for k, v in d.items() if k != "_pad"}
    ours = {x.cycle: x.as_dict() for x in ax.statuses()}
    common = set(ours) & set(theirs)
    assert len(common) >= 2, (sorted(ours), sorted(theirs))
    assert all(ours[c] == theirs[c] for c in common)
    ssub.delete()
    # Command: a status request built from the docs, answered and decoded.
    cmd = node.service_builder(svc("command")).request_response(cls["CommandRequest"], cls["CommandResponse"]).open()
    client = cmd.client_builder().create()
    req = cls["CommandRequest"](version=2, kind=0)
    pending = client.send_copy(req)
    deadline = time.monotonic() + 2
    resp = None
    while resp is None and time.monotonic() < deadline:
        r = pending.receive()
        if r is None:
            time.sleep(0.001)
            continue
        resp = docs_layout.decode(docs, "CommandResponse", ctypes.string_at(r.payload_ptr, docs["CommandResponse"]["size"]))
        r.delete()
    pending.delete()
    client.delete()
    assert resp is not None
    assert (resp["version"], resp["result"], bytes(resp["message"][: resp["message_len"]])) == (2, 0, b"ok")
    assert resp["state"] == 2 and resp["cycle"] > 0
    # Heartbeat: published from the docs' layout, the daemon sees a live supervisor.
    hb = node.service_builder(svc("supervisor")).publish_subscribe(cls["SupervisorHeartbeat"]).open()
    pub = hb.publisher_builder().create()
    t0 = time.monotonic()
    seen = False
    seq = 0
    while time.monotonic() - t0 < 3 and not seen:
        seq += 1
        pub.send_copy(cls["SupervisorHeartbeat"](seq=seq, version=1, pid=os.getpid()))
        time.sleep(0.1)
        seen = "supervisor_alive" in ax.status().flag_names
    pub.delete()
    assert seen, "the daemon did not count the docs-built heartbeat"


def test_the_supervisors_heartbeat_decodes(daemon, ax):
    sup = subprocess.Popen(
        [binary("ehs-supervisor"), "--config", str(daemon.config)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        first = ax.heartbeat(wait_s=5)
        time.sleep(0.35)
        later = ax.heartbeat(wait_s=2)
    finally:
        sup.send_signal(signal.SIGTERM)
        sup.wait(10)
    assert (first.version, first.pid) == (L.HEARTBEAT_VERSION, sup.pid)
    assert later.seq >= first.seq + 2 and later.time_ns > first.time_ns
    assert later.last_cycle > first.last_cycle
    assert later.level_name == "ok" and later.limit_names == []


def test_a_wrong_payload_layout_is_refused_with_its_service_and_types(daemon):
    node = _ipc.node(daemon.root)
    service = f"ehsd/{daemon.instance}/telemetry"

    class Shorter(ctypes.Structure):
        _fields_ = L.TelemetrySample._fields_[:-1]
        type_name = staticmethod(lambda: "ehsd.TelemetrySample.v2")

    class OldName(ctypes.Structure):
        _fields_ = L.TelemetrySample._fields_
        type_name = staticmethod(lambda: "ehsd.TelemetrySample.v1")

    for bad, says in [(Shorter, "ehsd.TelemetrySample.v2 (232 bytes"), (OldName, "ehsd.TelemetrySample.v1 (240 bytes")]:
        with pytest.raises(LayoutMismatch) as e:
            _ipc.open_pub_sub(node, service, bad, "here")
        msg = str(e.value)
        assert service in msg and says in msg and "different releases" in msg, msg


def test_a_request_of_another_version_is_refused_and_changes_nothing(ax):
    before = ax.command("status")
    for v in (0, 1, 3):
        r = ax.request(request("hold", version=v))
        assert (r.ok, r.result) == (False, "rejected")
        assert r.message.startswith(
            f"request version {v} refused: this ehsd reads ehsd.CommandRequest.v2 requests with version = 2"
        ), r.message
    after = ax.command("status")
    assert "hold" not in after.flags and after.state == before.state == "enabled"
    r = ax.request(request(99))
    assert (r.result, r.message) == ("rejected", "unknown command kind 99")


def test_a_command_past_its_deadline_is_not_applied(ax):
    before = ax.command("status")
    # A deadline already passed: the daemon answers timeout at pickup and never applies it.
    r = ax.request(request("hold", deadline_ns=time.clock_gettime_ns(time.CLOCK_MONOTONIC) - 1))
    assert (r.ok, r.result) == (False, "timeout"), r.message
    assert "not applied" in r.message, r.message
    time.sleep(0.3)
    after = ax.command("status")
    assert "hold" not in after.flags and after.state == before.state == "enabled"


def test_no_daemon_is_named(tmp_path):
    with pytest.raises(DaemonNotRunning) as e:
        Axis("nobody", root=tmp_path / "iox2", wait_s=0.2).open()
    assert "ehsd/nobody/telemetry does not exist" in str(e.value) and "waited 0.2 s" in str(e.value)


def test_a_commands_cycle_is_the_first_telemetry_sample_that_ran_with_it(ax):
    r = ax.command("hold", check=True)
    try:
        around = list(ax.telemetry(count=3, from_cycle=r.cycle - 1))
    finally:
        ax.command("release", check=True)
    assert [s.cycle for s in around] == [r.cycle - 1, r.cycle, r.cycle + 1]
    assert ["hold" in s.flag_names for s in around] == [False, True, True]
