"""One axis: the telemetry, status and command services of one running ehsd."""

import collections
import ctypes
import os
import struct
import time
from typing import Iterator, List, Optional, Sequence, Union

from . import _ipc
from . import _layout as L
from ._config import resolve
from .commands import REPLY_GRACE_S, Table, deadline_after, parse
from .errors import CommandRejected, DaemonNotRunning, LayoutMismatch, NoAnswer, TelemetryGap
from .payloads import CommandResponse, StatusSample, SupervisorHeartbeat, TelemetrySample

_SIZE = ctypes.sizeof(L.TelemetrySample)
_CYCLE = L.TelemetrySample.cycle.offset
_TIME = L.TelemetrySample.time_ns.offset
_VERSION = L.TelemetrySample.version.offset
_POLL_S = 0.001


def _u64(raw: bytes, offset: int) -> int:
    return struct.unpack_from("<Q", raw, offset)[0]


class TelemetryStream:
    """Consecutive telemetry samples (``cycle`` +1 each): iterate over it. A lost sample raises
    :class:`TelemetryGap` (``on_gap="raise"``) or is counted in ``gaps`` / ``lost``
    (``on_gap="count"``). Stops after `count` samples or `seconds` of daemon time."""

    def __init__(self, axis, count, seconds, from_cycle, on_gap, timeout_s, raw=False):
        if on_gap not in ("raise", "count"):
            raise ValueError(f"on_gap {on_gap!r}: expected 'raise' or 'count'")
        if count is not None and count < 1:
            raise ValueError(f"count {count}: must be at least 1")
        if seconds is not None and not seconds > 0:
            raise ValueError(f"seconds {seconds}: must be positive")
        self.received = 0
        self.gaps = 0
        self.lost = 0
        self._it = self._run(axis, count, seconds, from_cycle, on_gap, timeout_s, raw)

    def __iter__(self):
        return self

    def __next__(self):
        return next(self._it)

    def _gap(self, on_gap, service, prev, c):
        if c <= prev:
            raise TelemetryGap(
                f"{service}: cycle went back from {prev} to {c}: the daemon restarted", prev + 1, c
            )
        if on_gap == "raise":
            raise TelemetryGap(
                f"{service}: {c - prev - 1} samples lost after cycle {prev} (next was {c}); "
                "this client read too slowly (the buffer holds 2 s) or the samples were older "
                "than the buffer",
                prev + 1,
                c,
            )
        self.gaps += 1
        self.lost += c - prev - 1

    def _run(self, axis, count, seconds, from_cycle, on_gap, timeout_s, raw):
        service = axis.services["telemetry"]
        if from_cycle is None:
            # Only what is published from now on: what is queued is older.
            prev = None
            while (r := axis._receive_raw()) is not None:
                prev = _u64(r, _CYCLE)
            backlog = []
        else:
            prev = from_cycle - 1
            axis._drain_telemetry()
            backlog = [r for r in axis._recent if _u64(r, _CYCLE) >= from_cycle]
        started = False
        first_time = None
        for r in self._samples(axis, backlog, service, timeout_s):
            c = _u64(r, _CYCLE)
            if prev is not None and c != prev + 1:
                self._gap(on_gap, service, prev, c)
            prev = c
            if not started:
                v = struct.unpack_from("<I", r, _VERSION)[0]
                if v != L.SAMPLE_VERSION:
                    raise LayoutMismatch(
                        f"{service}: sample version {v}, this client reads version {L.SAMPLE_VERSION}"
                    )
                started = True
            t = _u64(r, _TIME)
            if seconds is not None:
                if first_time is None:
                    first_time = t
                elif t - first_time >= seconds * 1e9:
                    return
            self.received += 1
            yield r if raw else TelemetrySample.from_buffer_copy(r)
            if count is not None and self.received >= count:
                return

    @staticmethod
    def _samples(axis, backlog, service, timeout_s):
        """The backlog, then every new sample; NoAnswer after `timeout_s` without one."""
        yield from backlog
        idle = time.monotonic()
        while True:
            r = axis._receive_raw()
            if r is None:
                if time.monotonic() - idle > timeout_s:
                    raise NoAnswer(
                        f"no telemetry sample on {service} for {timeout_s} s: the daemon stopped or hangs"
                    )
                time.sleep(_POLL_S)
                continue
            idle = time.monotonic()
            yield r


class Axis:
    """The services of one ehsd instance. ``with Axis(config="ehsd.toml") as ax:`` — the
    instance and IPC root come from the config's ``[telemetry]`` (``EHSD_IPC_ROOT`` overrides
    the root as for every ehsd process); `instance` and `root` override both. Opening waits up
    to `wait_s` for the daemon. Not thread-safe: use one Axis per thread."""

    def __init__(
        self,
        instance: Optional[str] = None,
        *,
        config: Union[str, os.PathLike, None] = None,
        root: Union[str, os.PathLike, None] = None,
        wait_s: float = 10.0,
    ):
        self.instance, self.root = resolve(instance, config, root)
        self.services = {k: v.format(instance=self.instance) for k, v in L.SERVICES.items()}
        self.wait_s = wait_s
        self._where = f"IPC root {self.root}" if self.root else "iceoryx2's default root"
        self._node = None
        self._ports: List = []
        self._last_status: Optional[StatusSample] = None
        self._heartbeat_sub = None
        # The samples already received, as far back as the daemon's buffer reaches (2 s), so
        # that `from_cycle` can go back to a cycle whatever was read since.
        self._recent = collections.deque(maxlen=L.QOS["telemetry"]["subscriber_max_buffer_size"])

    # ---- connection ----

    def __enter__(self) -> "Axis":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> "Axis":
        """Connects once the daemon serves its services (up to `wait_s`)."""
        if self._node is not None:
            return self
        node = _ipc.node(self.root)
        deadline = time.monotonic() + self.wait_s
        while True:
            try:
                tel = _ipc.open_pub_sub(node, self.services["telemetry"], L.TelemetrySample, self._where)
                st = _ipc.open_pub_sub(node, self.services["status"], L.StatusSample, self._where)
                cmd = _ipc.open_command(node, self.services["command"], self._where)
                if tel.dynamic_config.number_of_publishers == 0:
                    reason = f"{self.services['telemetry']} has no publisher: ehsd is not running"
                elif cmd.dynamic_config.number_of_servers == 0:
                    reason = f"no ehsd serves {self.services['command']}"
                else:
                    break
            except DaemonNotRunning as e:
                reason = str(e)
            if time.monotonic() >= deadline:
                raise DaemonNotRunning(f"{reason} (instance {self.instance!r}, {self._where}; waited {self.wait_s} s)")
            time.sleep(0.05)
        self._node = node
        self._tsub = tel.subscriber_builder().create()
        self._ssub = st.subscriber_builder().create()
        self._client = cmd.client_builder().create()
        self._ports = [self._tsub, self._ssub, self._client]
        return self

    def close(self) -> None:
        for p in self._ports:
            p.delete()
        self._ports = []
        self._heartbeat_sub = None
        self._node = None

    def _need(self):
        if self._node is None:
            raise RuntimeError("Axis is not open: use `with Axis(...) as ax:` or ax.open()")

    # ---- telemetry ----

    def _receive_raw(self) -> Optional[bytes]:
        s = self._tsub.receive()
        if s is None:
            return None
        try:
            r = ctypes.string_at(s.payload_ptr, _SIZE)
        finally:
            s.delete()
        self._recent.append(r)
        return r

    def _drain_telemetry(self) -> None:
        while self._receive_raw() is not None:
            pass

    def telemetry(
        self,
        count: Optional[int] = None,
        seconds: Optional[float] = None,
        *,
        from_cycle: Optional[int] = None,
        on_gap: str = "raise",
        timeout_s: float = 1.0,
    ) -> TelemetryStream:
        """Consecutive :class:`TelemetrySample` objects: those published after the call, or
        with `from_cycle` from that cycle on, as far back as the last 2 s (e.g. from a command
        response's ``cycle``; older ones are a gap). Without `count` and `seconds` it runs until the daemon
        stops (:class:`NoAnswer` after `timeout_s` without a sample)."""
        self._need()
        return TelemetryStream(self, count, seconds, from_cycle, on_gap, timeout_s)

    def telemetry_frame(
        self,
        seconds: Optional[float] = None,
        *,
        count: Optional[int] = None,
        fields: Optional[Sequence[str]] = None,
        from_cycle: Optional[int] = None,
        on_gap: str = "raise",
        output: str = "auto",
    ):
        """Telemetry as columns: a pandas DataFrame if pandas is installed, else a dict of
        numpy arrays if numpy is, else a dict of lists (``output`` = "pandas", "numpy" or
        "lists" chooses). `fields` picks columns (default every field)."""
        self._need()
        if seconds is None and count is None:
            raise ValueError("telemetry_frame: give seconds or count")
        names = list(fields) if fields is not None else TelemetrySample.field_names()
        unknown = [n for n in names if n not in TelemetrySample.field_names()]
        if unknown:
            raise ValueError(f"unknown fields {unknown}; valid: {', '.join(TelemetrySample.field_names())}")
        stream = TelemetryStream(self, count, seconds, from_cycle, on_gap, 1.0, raw=True)
        raws = list(stream)
        return _columns(raws, names, output)

    def wait_state(self, state: str, timeout_s: float = 5.0) -> TelemetrySample:
        """The first telemetry sample in `state` ("enabled", "fault", ...)."""
        if state not in L.STATES.values():
            raise ValueError(f"state {state!r}: expected one of {', '.join(L.STATES.values())}")
        deadline = time.monotonic() + timeout_s
        for s in self.telemetry(on_gap="count"):
            if s.state_name == state:
                return s
            if time.monotonic() > deadline:
                raise NoAnswer(f"{self.services['telemetry']}: not {state} within {timeout_s} s (state {s.state_name})")
        raise AssertionError("unreachable")

    # ---- status and heartbeat ----

    def status(self, *, fresh: bool = False, wait_s: float = 1.0) -> StatusSample:
        """The latest :class:`StatusSample` (10 Hz); `fresh`: one published after the call."""
        self._need()
        newest = None
        while (s := self._ssub.receive()) is not None:
            newest = _ipc.copy_payload(s, StatusSample)
        if newest is not None and not fresh:
            self._last_status = newest
        if not fresh and self._last_status is not None:
            return self._checked_status(self._last_status)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            s = self._ssub.receive()
            if s is not None:
                self._last_status = _ipc.copy_payload(s, StatusSample)
                return self._checked_status(self._last_status)
            time.sleep(0.005)
        raise NoAnswer(f"no status sample on {self.services['status']} within {wait_s} s")

    def statuses(self) -> List[StatusSample]:
        """Every status sample received since the last call (up to 64), oldest first."""
        self._need()
        out = []
        while (s := self._ssub.receive()) is not None:
            out.append(self._checked_status(_ipc.copy_payload(s, StatusSample)))
        if out:
            self._last_status = out[-1]
        return out

    def _checked_status(self, s: StatusSample) -> StatusSample:
        if s.version != L.STATUS_VERSION:
            raise LayoutMismatch(f"{self.services['status']}: status version {s.version}, this client reads {L.STATUS_VERSION}")
        return s

    def heartbeat(self, wait_s: float = 1.0) -> SupervisorHeartbeat:
        """The supervisor's latest heartbeat (:class:`NoAnswer` if none within `wait_s`)."""
        self._need()
        service = self.services["supervisor"]
        if self._heartbeat_sub is None:
            svc = _ipc.open_pub_sub(self._node, service, L.SupervisorHeartbeat, self._where)
            self._heartbeat_sub = svc.subscriber_builder().create()
            self._ports.append(self._heartbeat_sub)
        deadline = time.monotonic() + wait_s
        newest = None
        while newest is None and time.monotonic() < deadline:
            while (s := self._heartbeat_sub.receive()) is not None:
                newest = _ipc.copy_payload(s, SupervisorHeartbeat)
            if newest is None:
                time.sleep(0.005)
        if newest is None:
            raise NoAnswer(f"no heartbeat on {service} within {wait_s} s: is ehs-supervisor running?")
        return newest

    # ---- commands ----

    def command(
        self,
        command: Optional[str] = None,
        *args: str,
        reference: Optional[Table] = None,
        gains: Optional[Table] = None,
        timeout_s: float = 2.0,
        check: bool = False,
    ) -> CommandResponse:
        """One command, as ehs-ctl sends it: ``"status"``, ``"enable"``, ``"disable"``,
        ``"reset"``, ``"hold"``, ``"release"``, ``"interlock"``, ``"controller pi"``,
        ``"reference"`` with ``reference=`` (dict, TOML text or a file's path), ``"gains ppc"``
        with ``gains=`` (dict, dotted keys allowed). Returns the daemon's answer; with
        `check`, a refusal raises :class:`CommandRejected`. The command's deadline is
        `timeout_s` from now: the daemon applies it by then or never (result ``"timeout"``:
        not applied, and never will be)."""
        kind, req = parse(command, args, reference, gains)
        r = self.request(req, timeout_s=timeout_s, name=kind)
        if check and not r.ok:
            raise CommandRejected(r)
        return r

    def request(self, req: L.CommandRequest, *, timeout_s: float = 2.0, name: Optional[str] = None) -> CommandResponse:
        """Sends a raw :class:`CommandRequest` and waits for its response. A request without a
        deadline (``deadline_ns`` 0) gets `timeout_s` from now, as ehs-ctl's ``--timeout-ms``;
        the answer is awaited until ``REPLY_GRACE_S`` past the deadline."""
        self._need()
        service = self.services["command"]
        name = name or L.COMMAND_KINDS.get(req.kind, f"kind {req.kind}")
        if req.deadline_ns == 0:
            req = L.CommandRequest.from_buffer_copy(req)
            req.deadline_ns = deadline_after(timeout_s)
        now_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
        wait_until = time.monotonic() + max(req.deadline_ns - now_ns, 0) / 1e9 + REPLY_GRACE_S
        pending = self._client.send_copy(req)
        try:
            if pending.number_of_server_connections == 0:
                raise DaemonNotRunning(f"no ehsd serves {service}: the daemon stopped")
            while True:
                r = pending.receive()
                if r is not None:
                    raw = _ipc.copy_payload(r, L.CommandResponse)
                    break
                if time.monotonic() > wait_until:
                    raise NoAnswer(
                        f"no response on {service} by the command's deadline (waited {REPLY_GRACE_S} s "
                        "past it): the daemon is busy or hung; it applies a command by "
                        "its deadline or never, so it will not act on this one now, but whether it did "
                        "in time is unknown (see status)"
                    )
                time.sleep(0.0005)
        finally:
            pending.delete()
        if raw.version != L.COMMAND_VERSION:
            raise LayoutMismatch(f"{service}: response version {raw.version}, this client reads {L.COMMAND_VERSION}")
        return CommandResponse(name, raw)


def _columns(raws: List[bytes], names: List[str], output: str):
    if output not in ("auto", "pandas", "numpy", "lists"):
        raise ValueError(f"output {output!r}: expected auto, pandas, numpy or lists")
    np = pd = None
    if output in ("auto", "numpy", "pandas"):
        try:
            import numpy as np
        except ImportError:
            if output != "auto":
                raise
    if output in ("auto", "pandas") and np is not None:
        try:
            import pandas as pd
        except ImportError:
            if output == "pandas":
                raise
    if np is None:
        samples = [TelemetrySample.from_buffer_copy(r) for r in raws]
        return {n: [getattr(s, n) for s in samples] for n in names}
    arr = np.frombuffer(b"".join(raws), dtype=np.dtype(L.TelemetrySample))
    cols = {n: arr[n].copy() for n in names}
    return pd.DataFrame(cols) if pd is not None else cols
