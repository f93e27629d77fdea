"""iceoryx2 the way the ehsd processes use it: the same config with the ehsd root, and services
opened (never created) with the generated payload types, errors translated into messages that
name the service."""

import ctypes
import itertools
import os
from typing import Optional

import iceoryx2 as iox2

from . import _layout as L
from .errors import DaemonNotRunning, EhsdError, LayoutMismatch

_nodes = itertools.count()


def _quiet() -> None:
    # iceoryx2 logs to stdout at Info, including "No config file was loaded"; like the ehsd
    # tools, only errors get through unless IOX2_LOG_LEVEL says otherwise.
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)


def node(root: Optional[str]) -> "iox2.Node":
    """A node with iceoryx2's global config (its config file, or defaults) and `root`, if
    given, as its root path: what every ehsd process does."""
    _quiet()
    cfg = iox2.config.global_config()
    if root is not None:
        cfg.global_cfg.root_path = iox2.Path.new(root.rstrip("/") + "/")
    name = iox2.NodeName.new(f"ehsd-py-{os.getpid()}-{next(_nodes)}")
    return (
        iox2.NodeBuilder.new()
        .name(name)
        .config(cfg)
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )


def describe(t) -> str:
    return f"{iox2.get_type_name(t)} ({ctypes.sizeof(t)} bytes, alignment {ctypes.alignment(t)})"


def _why(e: Exception) -> str:
    return str(e.args[0]) if e.args else type(e).__name__


def _open(builder, service: str, where: str, types: str):
    try:
        return builder.open()
    except (iox2.PublishSubscribeOpenError, iox2.RequestResponseOpenError) as e:
        why = _why(e)
        if why == "DoesNotExist":
            raise DaemonNotRunning(
                f"{service} does not exist under {where}: is ehsd running with that instance "
                "and IPC root ([telemetry] instance and root_path of its config, EHSD_IPC_ROOT)?"
            ) from None
        if why.startswith("Incompatible") and "Types" in why:
            raise LayoutMismatch(
                f"{service} exists with another payload layout than this client's {types}: "
                "the daemon and ehsd-client come from different releases "
                "(docs/telemetry.md lists the daemon's layouts)"
            ) from None
        raise EhsdError(f"{service}: iceoryx2 refused to open it ({why})") from None


def open_pub_sub(n, service: str, payload, where: str):
    b = n.service_builder(iox2.ServiceName.new(service)).publish_subscribe(payload)
    return _open(b, service, where, describe(payload))


def open_command(n, service: str, where: str, request=L.CommandRequest, response=L.CommandResponse):
    b = n.service_builder(iox2.ServiceName.new(service)).request_response(request, response)
    return _open(b, service, where, f"{describe(request)} -> {describe(response)}")


def copy_payload(sample, cls):
    """The payload as a `cls` copy, and the sample released (a subscriber may hold only a few)."""
    try:
        return cls.from_buffer_copy(ctypes.string_at(sample.payload_ptr, ctypes.sizeof(cls)))
    finally:
        sample.delete()
