"""A small protocol-2 pickle writer that emulates the files SMPL-family models ship as.

It writes opcodes by hand so that the bytes match what the original writers produced:
Python 2 cPickle (array bytes as SHORT_BINSTRING/BINSTRING, text as byte strings) or
Python 3 `pickle` at protocol 2 (array bytes through `_codecs.encode`, text as BINUNICODE).
Nothing here ever unpickles: chumpy and 2015 scipy are not needed (nor importable).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Ch", "Select", "Csc", "Py2Str", "Global", "Reduce", "dumps"]


@dataclass
class Ch:
    """A `chumpy.ch.Ch` object: its value is `x`."""

    x: np.ndarray


@dataclass
class Select:
    """A `chumpy.reordering.Select`: value = a.ravel()[idxs].reshape(preferred_shape)."""

    a: Any
    idxs: np.ndarray
    preferred_shape: tuple[int, ...]


@dataclass
class Csc:
    """A `scipy.sparse.csc.csc_matrix` as 2015-era scipy pickled it."""

    shape: tuple[int, int]
    data: np.ndarray
    indices: np.ndarray
    indptr: np.ndarray
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Global:
    """A bare global reference (module, name)."""

    module: str
    name: str


@dataclass
class Reduce:
    """`callable(*args)` as a REDUCE opcode (used only for hostile test files)."""

    func: Global
    args: tuple


class Py2Str(bytes):
    """A Python 2 `str` (byte string): written as SHORT_BINSTRING/BINSTRING in both styles."""


def _dtype_str(dt: np.dtype) -> str:
    return dt.str.lstrip("<>|=")


class _Writer:
    def __init__(self, style: str) -> None:
        if style not in ("py2", "py3"):
            raise ValueError(f"style must be py2 or py3, got {style!r}")
        self.style = style
        self.out = bytearray(b"\x80\x02")
        self.memo: dict[Any, int] = {}

    # -- memo -------------------------------------------------------------------------
    def put(self, key: Any = None) -> None:
        idx = len(self.memo)
        self.memo[key if key is not None else ("anon", idx)] = idx
        self.out += b"q" + bytes([idx]) if idx < 256 else b"r" + struct.pack("<I", idx)

    def get(self, key: Any) -> bool:
        idx = self.memo.get(key)
        if idx is None:
            return False
        self.out += b"h" + bytes([idx]) if idx < 256 else b"j" + struct.pack("<I", idx)
        return True

    def glob(self, module: str, name: str) -> None:
        key = ("global", module, name)
        if not self.get(key):
            self.out += b"c" + module.encode() + b"\n" + name.encode() + b"\n"
            self.put(key)

    # -- scalars ----------------------------------------------------------------------
    def int_(self, v: int) -> None:
        if 0 <= v < 256:
            self.out += b"K" + bytes([v])
        elif 0 <= v < 65536:
            self.out += b"M" + struct.pack("<H", v)
        elif -(2**31) <= v < 2**31:
            self.out += b"J" + struct.pack("<i", v)
        else:
            n = (v.bit_length() + 8) // 8
            self.out += b"\x8a" + bytes([n]) + v.to_bytes(n, "little", signed=True)

    def binstring(self, b: bytes) -> None:
        if len(b) < 256:
            self.out += b"U" + bytes([len(b)]) + b
        else:
            self.out += b"T" + struct.pack("<I", len(b)) + b
        self.put()

    def unicode(self, s: str) -> None:
        raw = s.encode("utf-8", "surrogatepass")
        self.out += b"X" + struct.pack("<I", len(raw)) + raw
        self.put()

    def text(self, s: str) -> None:
        """A text value: a py2 byte string, or a py3 str."""
        if self.style == "py2":
            self.binstring(s.encode("latin1"))
        else:
            self.unicode(s)

    def raw_bytes(self, b: bytes) -> None:
        """Array payload bytes: BINSTRING (py2) or _codecs.encode(latin1 text) (py3)."""
        if self.style == "py2":
            self.binstring(b)
        elif len(b) == 0:
            self.glob("__builtin__", "bytes")
            self.out += b")R"
            self.put()
        else:
            self.glob("_codecs", "encode")
            self.unicode(b.decode("latin1"))
            self.text_key("latin1")
            self.out += b"\x86R"
            self.put()

    def text_key(self, s: str) -> None:
        key = ("text", s)
        if not self.get(key):
            raw = s.encode("utf-8")
            self.out += b"X" + struct.pack("<I", len(raw)) + raw
            self.put(key)

    def bool_(self, v: bool) -> None:
        self.out += b"\x88" if v else b"\x89"

    # -- containers -------------------------------------------------------------------
    def tuple_(self, items: tuple) -> None:
        if len(items) == 0:
            self.out += b")"
            return
        if len(items) <= 3:
            for it in items:
                self.save(it)
            self.out += {1: b"\x85", 2: b"\x86", 3: b"\x87"}[len(items)]
        else:
            self.out += b"("
            for it in items:
                self.save(it)
            self.out += b"t"
        self.put()

    def list_(self, items: list) -> None:
        self.out += b"]"
        self.put()
        if items:
            self.out += b"("
            for it in items:
                self.save(it)
            self.out += b"e"

    def dict_(self, d: dict) -> None:
        self.out += b"}"
        self.put()
        items = list(d.items())
        for start in range(0, len(items), 1000):
            self.out += b"("
            for k, v in items[start : start + 1000]:
                self.save(k)
                self.save(v)
            self.out += b"u"

    def set_(self, s: set) -> None:
        self.glob("__builtin__", "set")
        self.list_(sorted(s))
        self.out += b"\x85"
        self.put()
        self.out += b"R"
        self.put()

    # -- numpy ------------------------------------------------------------------------
    def dtype(self, dt: np.dtype) -> None:
        key = ("dtype", dt.str)
        if self.get(key):
            return
        self.glob("numpy", "dtype")
        self.text_key(_dtype_str(dt)) if self.style == "py3" else self.binstring(_dtype_str(dt).encode())
        if self.style == "py2":
            self.out += b"K\x00K\x01"  # Python 2 numpy passed align/copy as ints 0, 1
        else:
            self.out += b"\x89\x88"
        self.out += b"\x87"
        self.put()
        self.out += b"R"
        self.put(key)
        order = "|" if dt.itemsize == 1 or dt.byteorder == "|" else "<"
        self.out += b"(K\x03"
        self.text(order) if self.style == "py3" else self.binstring(order.encode())
        self.out += b"NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00t"
        self.put()
        self.out += b"b"

    def ndarray(self, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a)
        if a.dtype.byteorder == ">":
            raise ValueError("big-endian arrays are not emulated")
        self.glob("numpy.core.multiarray", "_reconstruct")
        self.glob("numpy", "ndarray")
        self.int_(0)
        self.out += b"\x85"
        self.put()
        self.raw_bytes(b"b")
        self.out += b"\x87"
        self.put()
        self.out += b"R"
        self.put()
        # state: (version, shape, dtype, is_fortran, rawdata)
        self.out += b"("
        self.int_(1)
        self.tuple_(tuple(int(s) for s in a.shape))
        self.dtype(a.dtype)
        self.bool_(False)
        self.raw_bytes(a.tobytes())
        self.out += b"t"
        self.put()
        self.out += b"b"

    def newobj(self, module: str, name: str, state: dict) -> None:
        self.glob(module, name)
        self.out += b")\x81"
        self.put()
        self.dict_(state)
        self.out += b"b"

    # -- dispatch ---------------------------------------------------------------------
    def save(self, v: Any) -> None:
        if v is None:
            self.out += b"N"
        elif isinstance(v, (bool, np.bool_)):
            self.bool_(bool(v))
        elif isinstance(v, (int, np.integer)):
            self.int_(int(v))
        elif isinstance(v, (float, np.floating)):
            self.out += b"G" + struct.pack(">d", float(v))
        elif isinstance(v, Py2Str):
            self.binstring(bytes(v))
        elif isinstance(v, bytes):
            self.raw_bytes(v)
        elif isinstance(v, str):
            self.text(v)
        elif isinstance(v, tuple):
            self.tuple_(v)
        elif isinstance(v, list):
            self.list_(v)
        elif isinstance(v, dict):
            self.dict_(v)
        elif isinstance(v, (set, frozenset)):
            self.set_(set(v))
        elif isinstance(v, np.ndarray):
            self.ndarray(v)
        elif isinstance(v, Ch):
            self.newobj(
                "chumpy.ch",
                "Ch",
                {
                    "_dirty_vars": set(),
                    "_itr": None,
                    "x": v.x,
                    "_cache": {"drs": {}},
                    "_depends_on_deps": {},
                    "_status": "undefined",
                },
            )
        elif isinstance(v, Select):
            self.newobj(
                "chumpy.reordering",
                "Select",
                {
                    "_dirty_vars": {"a", "idxs"},
                    "a": v.a,
                    "idxs": v.idxs,
                    "preferred_shape": tuple(int(s) for s in v.preferred_shape),
                    "_cache": {"drs": {}},
                    "_status": "undefined",
                },
            )
        elif isinstance(v, Csc):
            state = {
                "_shape": tuple(int(s) for s in v.shape),
                "data": v.data,
                "indices": v.indices,
                "indptr": v.indptr,
                "maxprint": 50,
            }
            state.update(v.extra)
            self.newobj("scipy.sparse.csc", "csc_matrix", state)
        elif isinstance(v, Global):
            self.glob(v.module, v.name)
        elif isinstance(v, Reduce):
            self.save(v.func)
            self.tuple_(v.args)
            self.out += b"R"
            self.put()
        else:
            raise TypeError(f"cannot emulate pickling of {type(v).__name__}")


def dumps(obj: Any, style: str) -> bytes:
    """Pickle `obj` at protocol 2 in the given style ('py2' or 'py3')."""
    w = _Writer(style)
    w.save(obj)
    w.out += b"."
    return bytes(w.out)
