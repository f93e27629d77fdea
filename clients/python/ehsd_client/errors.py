"""What can go wrong between a script and the daemon; every message names the service or the
argument it is about."""


class EhsdError(Exception):
    """Base of every ehsd_client error."""


class DaemonNotRunning(EhsdError):
    """No ehsd serves the instance under that IPC root (or it stopped)."""


class LayoutMismatch(EhsdError):
    """The daemon's payloads are not the ones this client declares (type name, size,
    alignment or version): the client and the daemon come from different releases."""


class TelemetryGap(EhsdError):
    """Telemetry samples were lost between the daemon and this client (its buffer holds 2 s)."""

    def __init__(self, message: str, expected: int, got: int):
        super().__init__(message)
        self.expected = expected
        self.got = got


class NoAnswer(EhsdError, TimeoutError):
    """Nothing arrived in time: no response to a command, no telemetry or status sample."""


class CommandError(EhsdError, ValueError):
    """A command this client cannot build (unknown name, missing argument, bad TOML); nothing
    was sent. The daemon's own refusals come back as a response with ``ok == False``."""


class CommandRejected(EhsdError):
    """Raised by ``Axis.command(..., check=True)`` when the daemon did not apply the command."""

    def __init__(self, response):
        super().__init__(f"{response.command}: {response.result}: {response.message}")
        self.response = response
