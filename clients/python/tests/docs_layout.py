"""A reader of docs/telemetry.md's layout tables, as a third party would write one from the
docs alone: ctypes classes and struct-based decoders built from nothing but the tables."""

import ctypes
import re
import struct
from pathlib import Path

SCALARS = {
    "u8": ("B", ctypes.c_uint8),
    "u16": ("H", ctypes.c_uint16),
    "u32": ("I", ctypes.c_uint32),
    "u64": ("Q", ctypes.c_uint64),
    "i32": ("i", ctypes.c_int32),
    "f64": ("d", ctypes.c_double),
}

_HEAD = re.compile(r"^(?:Type name `([^`]+)`, )?(\d+) bytes, alignment (\d+)")
_ROW = re.compile(r"^\| (\d+) \| (\d+) \| `([^`]+)` \| ([A-Za-z0-9_]+)(?:\[(\d+)\])? \|")


def parse(doc: str) -> dict:
    """name -> {type_name, size, align, members: [(offset, size, name, type, len)]}."""
    out = {}
    for m in re.finditer(r"<!-- layout:(\w+):begin[^>]*-->\n(.*?)<!-- layout:\1:end -->", doc, re.S):
        name, body = m.group(1), m.group(2)
        lines = body.splitlines()
        head = _HEAD.match(lines[0])
        assert head, f"{name}: no size line in {lines[0]!r}"
        members = []
        for line in lines:
            r = _ROW.match(line)
            if r:
                members.append((int(r[1]), int(r[2]), r[3], r[4], int(r[5] or 1)))
        out[name] = {
            "type_name": head[1] or "",
            "size": int(head[2]),
            "align": int(head[3]),
            "members": members,
        }
    return out


def read(repo: Path) -> dict:
    return parse((repo / "docs" / "telemetry.md").read_text())


def decode(layouts: dict, name: str, raw: bytes, base: int = 0) -> dict:
    """Every member of `name` from `raw` with struct.unpack_from (little-endian)."""
    out = {}
    for offset, size, member, ty, n in layouts[name]["members"]:
        at = base + offset
        if ty in SCALARS:
            code = SCALARS[ty][0]
            v = struct.unpack_from(f"<{n}{code}", raw, at)
            out[member] = v[0] if n == 1 else list(v)
        else:
            out[member] = decode(layouts, ty, raw, at)
    return out


def ctypes_class(layouts: dict, name: str, classes=None):
    """A ctypes Structure with the members of the table, and its type name."""
    classes = {} if classes is None else classes
    if name in classes:
        return classes[name]
    fields = []
    for _, _, member, ty, n in layouts[name]["members"]:
        t = SCALARS[ty][1] if ty in SCALARS else ctypes_class(layouts, ty, classes)
        fields.append((member, t * n if n > 1 else t))
    type_name = layouts[name]["type_name"]
    cls = type(name, (ctypes.Structure,), {"_fields_": fields, "type_name": staticmethod(lambda: type_name)})
    classes[name] = cls
    return cls
