"""The payloads as Python objects: the generated ctypes structures (``_layout``) with the names
of their codes, spelled as ehs-ctl and ehs-tap spell them."""

import ctypes
from typing import Dict, List

from . import _layout as L


def state_name(code: int) -> str:
    return L.STATES.get(code, "unknown")


def controller_name(code: int) -> str:
    return L.CONTROLLERS.get(code, "unknown")


def bit_names(bits: int, table: Dict[int, str]) -> List[str]:
    """Names of the set bits in bit order; a bit without a name reads ``bitN``."""
    return [table.get(b, f"bit{b}") for b in range(bits.bit_length()) if bits >> b & 1]


def fault_names(bits: int) -> List[str]:
    return bit_names(bits, L.FAULT_BITS)


def _plain(v):
    if isinstance(v, ctypes.Structure):
        return {n: _plain(getattr(v, n)) for n, _ in v._fields_ if not n.startswith("_")}
    if isinstance(v, ctypes.Array):
        return [_plain(x) for x in v]
    return v


class _Named:
    """Mixin: the fields as a dict and a short repr."""

    @classmethod
    def field_names(cls) -> List[str]:
        return [n for n, _ in cls._fields_ if not n.startswith("_")]

    def as_dict(self) -> dict:
        """Every field but padding; embedded structs as dicts, arrays as lists."""
        return _plain(self)

    def __repr__(self) -> str:
        shown = ", ".join(f"{n}={getattr(self, n)!r}" for n in self.field_names()[:4])
        return f"{type(self).__name__}({shown}, ...)"


class _StateNames:
    @property
    def state_name(self) -> str:
        return state_name(self.state)

    @property
    def controller_name(self) -> str:
        return controller_name(self.controller)

    @property
    def faults(self) -> List[str]:
        return fault_names(self.fault_bits)


class TelemetrySample(_Named, _StateNames, L.TelemetrySample):
    """One control cycle (docs/telemetry.md, ``TelemetrySample``), SI units."""

    @property
    def flag_names(self) -> List[str]:
        return bit_names(self.flags, L.TELEMETRY_FLAGS)


class StatusSample(_Named, _StateNames, L.StatusSample):
    """The daemon's 10 Hz loop statistics (docs/telemetry.md, ``StatusSample``)."""

    @property
    def flag_names(self) -> List[str]:
        return bit_names(self.flags, L.STATUS_FLAGS)

    @property
    def bus_name(self) -> str:
        return "can" if self.bus == 1 else "sim"


class SupervisorHeartbeat(_Named, L.SupervisorHeartbeat):
    """ehs-supervisor's 10 Hz heartbeat."""

    @property
    def level_name(self) -> str:
        return L.SUPERVISOR_LEVELS.get(self.level, "unknown")

    @property
    def limit_names(self) -> List[str]:
        return bit_names(self.active_limits, L.SUPERVISOR_LIMITS)


class CommandResponse:
    """The daemon's answer to one command, as ``ehs-ctl --json`` prints it."""

    def __init__(self, command: str, raw: L.CommandResponse):
        self.raw = raw
        self.command = command
        self.result = L.COMMAND_RESULTS.get(raw.result, "unknown")
        self.ok = raw.result == 0
        self.message = bytes(raw.message[: min(raw.message_len, L.MESSAGE_LEN)]).decode(
            "utf-8", errors="replace"
        )
        self.cycle = raw.cycle
        self.state = state_name(raw.state)
        self.controller = controller_name(raw.controller)
        self.fault_bits = raw.fault_bits
        self.faults = fault_names(raw.fault_bits)
        self.flags = bit_names(raw.flags, L.STATUS_FLAGS)

    def as_json(self) -> dict:
        """The object ``ehs-ctl --json`` prints (without its ``status`` part)."""
        return {
            "command": self.command,
            "result": self.result,
            "message": self.message,
            "cycle": self.cycle,
            "state": self.state,
            "controller": self.controller,
            "fault_bits": self.fault_bits,
            "faults": self.faults,
            "flags": self.flags,
        }

    def __repr__(self) -> str:
        return f"CommandResponse({self.command}: {self.result}: {self.message!r}, state {self.state})"
