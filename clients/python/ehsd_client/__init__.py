"""Script an ehsd rig from Python: telemetry, status and commands of a running ehsd over
iceoryx2 shared memory (docs/telemetry.md of the ehsd repository).

    from ehsd_client import Axis
    with Axis(config="config/ehsd.toml") as ax:
        for s in ax.telemetry(count=1000):
            print(s.cycle, s.yd_m, s.x1_meas_m, s.e_m)
        r = ax.command("hold")
        assert r.ok, r.message
"""

from . import _layout as layout
from .axis import Axis, TelemetryStream
from .commands import request
from .errors import (
    CommandError,
    CommandRejected,
    DaemonNotRunning,
    EhsdError,
    LayoutMismatch,
    NoAnswer,
    TelemetryGap,
)
from .payloads import CommandResponse, StatusSample, SupervisorHeartbeat, TelemetrySample

__version__ = "0.1.0"

__all__ = [
    "Axis",
    "TelemetryStream",
    "TelemetrySample",
    "StatusSample",
    "SupervisorHeartbeat",
    "CommandResponse",
    "request",
    "layout",
    "EhsdError",
    "DaemonNotRunning",
    "LayoutMismatch",
    "TelemetryGap",
    "NoAnswer",
    "CommandError",
    "CommandRejected",
]
