"""Commands as ehs-ctl sends them (docs/telemetry.md, "Commands" and "ehs-ctl"): a name, its
argument, and for ``reference`` / ``gains`` a TOML table. Only the syntax is checked here; the
daemon checks the meaning and answers why it refused."""

import ctypes
import os
import time
from pathlib import Path
from typing import Any, Mapping, Optional, Tuple, Union

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib
import tomli_w

from . import _layout as L
from ._config import load_toml
from .errors import CommandError

KIND = {name: code for code, name in L.COMMAND_KINDS.items()}
SOURCE = {name: code for code, name in L.COMMAND_SOURCES.items()}
CONTROLLER = {name: code for code, name in L.CONTROLLERS.items()}

#: ehs-ctl's command words and the request kind each one sends.
WORDS = {
    "status": "status",
    "enable": "enable",
    "disable": "disable",
    "reset": "reset-fault",
    "hold": "hold",
    "release": "release",
    "interlock": "interlock",
    "controller": "select-controller",
    "reference": "load-reference",
    "gains": "set-gains",
}

Table = Union[Mapping[str, Any], str, os.PathLike]


def _nested(table: Mapping[str, Any], what: str) -> dict:
    """Dotted keys (``"rho.rho_inf"``) as nested tables, as ehs-ctl's ``--set`` takes them."""
    out: dict = {}
    for key, value in table.items():
        if not isinstance(key, str) or not key:
            raise CommandError(f"{what}: key {key!r} is not a string")
        parts = key.split(".")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise CommandError(f"{what}: key {key!r} collides with {p!r}")
        if parts[-1] in node:
            raise CommandError(f"{what}: key {key!r} given twice")
        node[parts[-1]] = dict(value) if isinstance(value, Mapping) else value
    return out


def _reference_file(path: Path) -> dict:
    """The ``[reference]`` table of a TOML file; a relative profile ``path`` is made absolute
    against the file's folder (the daemon runs elsewhere), as ``ehs-ctl reference --file``."""
    table = load_toml(path, "reference", CommandError).get("reference")
    if not isinstance(table, dict):
        raise CommandError(f"reference {path}: no [reference] table")
    p = table.get("path")
    if isinstance(p, str) and not os.path.isabs(p):
        table["path"] = os.path.abspath(os.path.join(path.parent, p))
    return table


def table_text(table: Table, what: str) -> str:
    """The TOML text a request carries: a dict (dotted keys allowed), TOML text as it is, or
    (reference only) a file path with a ``[reference]`` table."""
    if isinstance(table, os.PathLike):
        if what != "reference":
            raise CommandError(f"{what}: give a dict or TOML text, not a file")
        text = tomli_w.dumps(_reference_file(Path(table)))
    elif isinstance(table, str):
        text = table
        try:
            tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise CommandError(f"{what}: not valid TOML: {e}") from None
    elif isinstance(table, Mapping):
        try:
            text = tomli_w.dumps(_nested(table, what))
        except TypeError as e:
            raise CommandError(f"{what}: {e}") from None
    else:
        raise CommandError(f"{what}: expected a dict or TOML text, got {type(table).__name__}")
    if len(text.encode()) > L.TEXT_LEN:
        raise CommandError(f"{what}: {len(text.encode())} bytes of TOML, at most {L.TEXT_LEN} fit")
    return text


#: How long past a request's deadline the answer is awaited (as ehs-ctl: the daemon's server
#: waits 50 ms past it for the loop, then answers).
REPLY_GRACE_S = 0.25


def deadline_after(timeout_s: float) -> int:
    """The deadline `timeout_s` from now, CLOCK_MONOTONIC ns (the daemon's clock: same host)."""
    if not timeout_s > 0:
        raise CommandError(f"timeout_s {timeout_s}: must be positive")
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC) + int(timeout_s * 1e9)


def request(
    kind: str,
    arg: int = 0,
    text: str = "",
    source: str = "operator",
    version: int = L.COMMAND_VERSION,
    deadline_ns: int = 0,
) -> L.CommandRequest:
    """A raw request; `kind` is a request kind name (``"load-reference"``) or code.
    `deadline_ns` (CLOCK_MONOTONIC): applied by then or never; 0 leaves it to the sender
    (:meth:`Axis.request` sets its `timeout_s` from now)."""
    code = KIND.get(kind, kind)
    if not isinstance(code, int):
        raise CommandError(f"command kind {kind!r}: expected one of {', '.join(KIND)}")
    b = text.encode()
    if len(b) > L.TEXT_LEN:
        raise CommandError(f"text is {len(b)} bytes, at most {L.TEXT_LEN} fit")
    if source not in SOURCE:
        raise CommandError(f"source {source!r}: expected one of {', '.join(SOURCE)}")
    r = L.CommandRequest(
        version=version, kind=code, source=SOURCE[source], arg_u32=arg, deadline_ns=deadline_ns
    )
    r.text_len = len(b)
    ctypes.memmove(r.text, b, len(b))
    return r


def parse(
    command: Optional[str],
    args: Tuple[str, ...],
    reference: Optional[Table],
    gains: Optional[Table],
) -> Tuple[str, L.CommandRequest]:
    """``("controller pi")``, ``("gains", "pi", gains={...})``, ``(reference={...})`` → (request
    kind name, request), as ehs-ctl builds them."""
    words = (command.split() if command else []) + [str(a) for a in args]
    if not words:
        if reference is not None and gains is None:
            words = ["reference"]
        else:
            raise CommandError(
                "no command: give a name (" + ", ".join(WORDS) + "), or reference=..."
            )
    name, rest = words[0], words[1:]
    kind = WORDS.get(name, name if name in KIND else None)
    if kind is None:
        raise CommandError(f"unknown command {name!r}: expected one of {', '.join(WORDS)}")
    takes_table = {"load-reference": "reference", "set-gains": "gains"}.get(kind)
    for key, value in (("reference", reference), ("gains", gains)):
        if value is not None and takes_table != key:
            raise CommandError(f"{name}: takes no {key}=")
    arg = 0
    if kind in ("select-controller", "set-gains"):
        if len(rest) != 1 or rest[0] not in CONTROLLER:
            raise CommandError(f"{name}: expected the controller, one of {', '.join(CONTROLLER)}")
        arg, rest = CONTROLLER[rest[0]], []
    if rest:
        raise CommandError(f"{name}: unexpected {' '.join(rest)!r}")
    text = ""
    if takes_table == "reference":
        if reference is None:
            raise CommandError(f"{name}: needs reference= (a dict, TOML text or a file path)")
        text = table_text(reference, "reference")
    elif takes_table == "gains":
        if not gains:
            raise CommandError(f"{name}: needs gains= (a dict of [controller.{words[1]}] keys)")
        text = table_text(gains, "gains")
    return kind, request(kind, arg, text)
