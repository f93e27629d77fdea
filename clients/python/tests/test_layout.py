"""The ctypes declarations are the Rust layouts, docs/telemetry.md's tables are too, and a
decoder written from the tables alone reads what the ctypes declarations write."""

import ctypes
import importlib.metadata
import random

import pytest

import docs_layout
from conftest import REPO
from ehsd_client import _layout as L

CLASSES = {name: getattr(L, name) for name in L.LAYOUTS}


@pytest.mark.parametrize("name", list(L.LAYOUTS))
def test_ctypes_classes_have_the_rust_offsets_sizes_and_alignment(name):
    type_name, size, align, members = L.LAYOUTS[name]
    cls = CLASSES[name]
    assert (ctypes.sizeof(cls), ctypes.alignment(cls)) == (size, align)
    got = [(n, getattr(cls, n).offset, getattr(cls, n).size) for n, _ in cls._fields_]
    assert got == members
    if type_name:
        assert cls.type_name() == type_name


def test_the_docs_tables_are_the_rust_layouts():
    docs = docs_layout.read(REPO)
    assert sorted(docs) == sorted(L.LAYOUTS)
    for name, (type_name, size, align, members) in L.LAYOUTS.items():
        d = docs[name]
        assert (d["type_name"], d["size"], d["align"]) == (type_name, size, align), name
        assert [(m[2], m[0], m[1]) for m in d["members"]] == members, name


def _fill(obj, rng):
    """Distinct values of the right type in every field (padding included)."""
    for n, t in obj._fields_:
        if isinstance(t, type) and issubclass(t, ctypes.Structure):
            _fill(getattr(obj, n), rng)
        elif isinstance(t, type) and issubclass(t, ctypes.Array):
            arr = getattr(obj, n)
            for i in range(len(arr)):
                arr[i] = rng.randrange(0, 1 << (8 * ctypes.sizeof(t._type_)))
        elif t is ctypes.c_double:
            setattr(obj, n, rng.uniform(-1e6, 1e6))
        elif t is ctypes.c_int32:
            setattr(obj, n, rng.randrange(-(1 << 31), 1 << 31))
        else:
            setattr(obj, n, rng.randrange(0, 1 << (8 * ctypes.sizeof(t))))


def _plain(v):
    if isinstance(v, ctypes.Structure):
        return {n: _plain(getattr(v, n)) for n, _ in v._fields_}
    if isinstance(v, ctypes.Array):
        return list(v)
    return v


@pytest.mark.parametrize("name", [n for n, v in L.LAYOUTS.items() if v[0]])
def test_a_decoder_from_the_docs_alone_reads_every_field(name):
    docs = docs_layout.read(REPO)
    rng = random.Random(name)
    obj = CLASSES[name]()
    _fill(obj, rng)
    raw = bytes(obj)
    assert docs_layout.decode(docs, name, raw) == _plain(obj)
    cls = docs_layout.ctypes_class(docs, name)
    assert (cls.type_name(), ctypes.sizeof(cls), ctypes.alignment(cls)) == L.LAYOUTS[name][:3]
    assert _plain(cls.from_buffer_copy(raw)) == _plain(obj)


def test_the_installed_iceoryx2_is_the_daemons():
    assert importlib.metadata.version("iceoryx2") == L.ICEORYX2_VERSION
