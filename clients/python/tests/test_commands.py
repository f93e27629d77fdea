"""Requests are built as ehs-ctl builds them: the same kind, argument, TOML table and deadline
for every command ehs-ctl has, checked against the requests the real ehs-ctl sends to a server
played by this test (so no daemon is needed); and what cannot be built is refused before
sending."""

import ctypes
import subprocess
import threading
import time
from pathlib import Path

import iceoryx2 as iox2
import pytest

try:
    import tomllib
except ModuleNotFoundError:
    import tomli as tomllib

from conftest import binary
from ehsd_client import Axis, CommandError, _ipc
from ehsd_client import _layout as L
from ehsd_client.commands import deadline_after, parse, request


class FakeDaemon:
    """A command server that records each request and answers "ok"."""

    def __init__(self, tmp: Path, instance: str):
        self.root = str(tmp / "iox2")
        self.instance = instance
        self.requests = []
        self._stop = False
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()
        assert self._ready.wait(10), "fake daemon did not start"

    def _serve(self):
        # iceoryx2 ports stay on the thread that made them.
        node = _ipc.node(self.root)
        name = iox2.ServiceName.new(L.SERVICES["command"].format(instance=self.instance))
        svc = node.service_builder(name).request_response(L.CommandRequest, L.CommandResponse).create()
        server = svc.server_builder().create()
        # Axis.open() looks for a telemetry publisher and the status service too.
        tel = node.service_builder(iox2.ServiceName.new(L.SERVICES["telemetry"].format(instance=self.instance)))
        publisher = tel.publish_subscribe(L.TelemetrySample).create().publisher_builder().create()
        status = node.service_builder(iox2.ServiceName.new(L.SERVICES["status"].format(instance=self.instance)))
        status = status.publish_subscribe(L.StatusSample).create()
        self._ready.set()
        while not self._stop:
            active = server.receive()
            if active is None:
                time.sleep(0.001)
                continue
            req = L.CommandRequest.from_buffer_copy(ctypes.string_at(active.payload_ptr, ctypes.sizeof(L.CommandRequest)))
            self.requests.append((time.clock_gettime_ns(time.CLOCK_MONOTONIC), req))
            resp = L.CommandResponse(version=L.COMMAND_VERSION, result=0, message_len=2)
            resp.message[0], resp.message[1] = ord("o"), ord("k")
            active.send_copy(resp)
            active.delete()
        server.delete()
        publisher.delete()

    def close(self):
        self._stop = True
        self._thread.join(5)


def _text(req) -> dict:
    return tomllib.loads(bytes(req.text[: req.text_len]).decode()) if req.text_len else {}


def _fields(req):
    return (req.version, req.kind, req.source, req.arg_u32, req._pad)


def _now_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def _deadline_masked(req) -> bytes:
    """The request's bytes with `deadline_ns` zeroed (it is compared on its own)."""
    masked = L.CommandRequest.from_buffer_copy(req)
    masked.deadline_ns = 0
    return bytes(masked)


def test_every_ehs_ctl_command_is_the_same_request_from_python(tmp_path):
    profile = tmp_path / "p.csv"
    profile.write_text("t,position\n0,0\n1,0.01\n")
    ref = tmp_path / "ref.toml"
    ref.write_text('[reference]\nkind = "profile"\npath = "p.csv"\nblend_s = 0.5\n[other]\nx = 1\n')
    cases = [
        (["status"], ("status",), {}),
        (["enable"], ("enable",), {}),
        (["disable"], ("disable",), {}),
        (["reset"], ("reset",), {}),
        (["hold"], ("hold",), {}),
        (["release"], ("release",), {}),
        (["interlock"], ("interlock",), {}),
        (["controller", "ppc"], ("controller ppc",), {}),
        (["controller", "pi"], ("controller", "pi"), {}),
        (["gains", "pi", "--set", "kp_per_s=120"], ("gains pi",), {"gains": {"kp_per_s": 120}}),
        (
            ["gains", "ppc", "--set", "k1=150", "--set", "rho.rho_inf=0.0005"],
            ("gains ppc",),
            {"gains": {"k1": 150, "rho.rho_inf": 0.0005}},
        ),
        (
            ["reference", "--kind", "sine", "--amplitude-m", "0.01", "--frequency-hz", "0.5"],
            (),
            {"reference": {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 0.5}},
        ),
        (
            ["reference", "--kind", "multisine", "--set", "components=[{amplitude_m=0.01,frequency_hz=0.2}]"],
            ("reference",),
            {"reference": 'kind = "multisine"\ncomponents = [{amplitude_m = 0.01, frequency_hz = 0.2}]\n'},
        ),
        (["reference", "--file", str(ref)], ("reference",), {"reference": ref}),
        (
            ["reference", "--csv", str(profile), "--blend-s", "0.5"],
            (),
            {"reference": {"kind": "profile", "path": str(profile), "blend_s": 0.5}},
        ),
    ]
    instance = f"fake{id(tmp_path) % 100000}"
    fake = FakeDaemon(tmp_path, instance)
    try:
        with Axis(instance, root=fake.root, wait_s=10) as ax:
            for i, (ctl_args, py_args, py_kw) in enumerate(cases):
                # ehs-ctl's deadline is its --timeout-ms from when it sends; Python's timeout_s.
                timeout_ms = 700 + 10 * i
                n = len(fake.requests)
                t0 = _now_ns()
                p = subprocess.run(
                    [binary("ehs-ctl"), "--instance", instance, "--root", fake.root, "--json",
                     "--timeout-ms", str(timeout_ms), *ctl_args],
                    capture_output=True,
                    text=True,
                    timeout=20,
                )
                assert p.returncode == 0, (ctl_args, p.stderr)
                assert len(fake.requests) == n + 1, ctl_args
                received, theirs = fake.requests[-1]
                assert t0 + timeout_ms * 10**6 <= theirs.deadline_ns <= received + timeout_ms * 10**6, ctl_args

                t0 = _now_ns()
                r = ax.command(py_args[0] if py_args else None, *py_args[1:], timeout_s=timeout_ms / 1000, **py_kw)
                assert r.ok and len(fake.requests) == n + 2, ctl_args
                received, sent = fake.requests[-1]
                assert t0 + timeout_ms * 10**6 <= sent.deadline_ns <= received + timeout_ms * 10**6, ctl_args

                _, ours = parse(py_args[0] if py_args else None, py_args[1:], py_kw.get("reference"), py_kw.get("gains"))
                assert ours.deadline_ns == 0, "parse leaves the deadline to the sender"
                assert _fields(ours) == _fields(theirs) == _fields(sent), ctl_args
                assert _text(ours) == _text(theirs), ctl_args
                assert bytes(ours.text[ours.text_len :]) == bytes(L.TEXT_LEN - ours.text_len), "zero after the text"
                assert _deadline_masked(sent) == bytes(ours), "Axis sends what parse built, with its deadline"
                if ours.text_len == 0:
                    # Byte for byte but the deadline (a TOML text may be written differently).
                    assert _deadline_masked(theirs) == bytes(ours), ctl_args
    finally:
        fake.close()


def test_a_request_keeps_a_deadline_it_was_given():
    now = _now_ns()
    d = deadline_after(1.5)
    assert now + 1_500_000_000 <= d <= _now_ns() + 1_500_000_000
    assert request("hold", deadline_ns=d).deadline_ns == d
    with pytest.raises(CommandError) as e:
        deadline_after(0)
    assert "timeout_s 0: must be positive" in str(e.value)


@pytest.mark.parametrize(
    "args, kw, says",
    [
        (("fly",), {}, "unknown command 'fly'"),
        (("controller",), {}, "expected the controller, one of ppc, pi"),
        (("controller mpc",), {}, "expected the controller"),
        (("gains pi",), {}, "needs gains="),
        (("reference",), {}, "needs reference="),
        (("hold",), {"gains": {"k1": 1}}, "hold: takes no gains="),
        (("reference",), {"reference": "kind = "}, "reference: not valid TOML"),
        (("reference",), {"reference": {"kind": "x" * 3000}}, "at most 2048 fit"),
        (("gains ppc",), {"gains": {"k1": 1, "k1.x": 2}}, "collides"),
        (("hold now",), {}, "unexpected 'now'"),
        ((None,), {}, "no command"),
    ],
)
def test_what_cannot_be_built_is_refused_naming_the_argument(args, kw, says):
    with pytest.raises(CommandError) as e:
        parse(args[0], args[1:], kw.get("reference"), kw.get("gains"))
    assert says in str(e.value)
