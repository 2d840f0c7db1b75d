"""Checks a MATLAB v5 ``.mat`` file before ``scipy.io.loadmat`` reads it.

scipy's reader (``scipy/io/matlab/_mio5_utils.pyx``, read on scipy 1.17) trusts the file, and
some corrupt files kill the interpreter instead of raising:

- a data element's type code indexes a C table of 20 dtypes without a bounds check: a numeric or
  char element of an unknown type (0, 8, 10, 11, 14, 15 or ≥ 19; one flipped byte does it)
  dereferences a NULL or stray pointer (segmentation fault, bus error);
- a cell or struct array allocates ``prod(dims)`` entries before reading one (a flipped high
  byte of a dimension: gigabytes filled with ``None``, minutes);
- nested cells recurse in C with no depth limit (a small compressed file can overflow the stack);
- a field-name length of 0 divides by zero, and an element's byte count is allocated before it is
  checked against the file (a name claiming 2 GiB is allocated first).

:func:`check_mat5` walks the elements scipy will read, in the order it reads them, and refuses the
file where any of the above would happen. scipy reads the header of every variable up to the last
one asked for and the whole of the variables asked for (``loadmat(variable_names=...)``), so that
is what is walked; a file that passes is read by scipy at the same offsets over the same bytes.
The walk is stricter than scipy (an element must lie inside its parent, dimensions are not
negative, only cell, struct, char and numeric arrays may appear in the variables read), which no
file written by MATLAB or scipy breaks. Compressed variables are inflated with :mod:`zlib` as scipy
does; only their headers when they are not read.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path
from typing import Any, Sequence

from armo.errors import ArmoError, CalibrationFileError

__all__ = ["check_mat5"]

#: Element type codes scipy's dtype table holds (miINT8 .. miUTF32), with their item sizes.
_ITEM_BYTES = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 9: 8, 12: 8, 13: 8, 16: 1, 17: 2, 18: 4}
_MI_INT8, _MI_INT32, _MI_UINT32, _MI_MATRIX, _MI_COMPRESSED, _MI_UTF8 = 1, 5, 6, 14, 15, 16
_CELL, _STRUCT, _OBJECT, _CHAR, _SPARSE, _OPAQUE = 1, 2, 3, 4, 5, 17
_NUMERIC = range(6, 16)  # mxDOUBLE_CLASS .. mxUINT64_CLASS
_CLASS_NAMES = {_OBJECT: "a MATLAB object", _SPARSE: "a sparse matrix", 16: "a function handle", _OPAQUE: "an opaque object"}
#: Cells nested deeper than this are refused (Label3D's ``params`` nests 3 deep).
MAX_DEPTH = 32
#: Largest variable, uncompressed, that is inflated to be checked: camera parameters are kilobytes.
MAX_VARIABLE_BYTES = 64 << 20


class _Corrupt(Exception):
    """Raised inside the walk; :func:`check_mat5` turns it into a :class:`CalibrationFileError`."""


class _Stream:
    """Bytes of one variable, ``data[start:end]``; inflated on demand for compressed ones."""

    def __init__(self, data: bytes, start: int, end: int, inflate: bool) -> None:
        self._raw = data
        self._inflater = zlib.decompressobj() if inflate else None
        self._raw_pos = start
        self._raw_end = end
        self.data: bytes | bytearray = bytearray() if inflate else data
        self.pos = 0 if inflate else start
        self.end = len(self.data) if inflate else end

    def need(self, n: int) -> None:
        """Makes ``n`` bytes from ``pos`` available, else :class:`_Corrupt`."""
        if n < 0 or self.pos + n > self.end:
            if self._inflater is None or self.pos + n > MAX_VARIABLE_BYTES + 8:
                raise _Corrupt(f"an element of {n} bytes runs past the end of its variable")
            self._inflate(self.pos + n)
            if self.pos + n > self.end:
                raise _Corrupt(f"an element of {n} bytes runs past the end of the compressed variable")

    def _inflate(self, length: int) -> None:
        inflater = self._inflater
        assert inflater is not None
        while len(self.data) < length:
            block = inflater.unconsumed_tail  # input left over by the previous bounded call
            if not block:
                if self._raw_pos >= self._raw_end:
                    break
                block = self._raw[self._raw_pos : min(self._raw_end, self._raw_pos + 131072)]
                self._raw_pos += len(block)
            try:
                self.data += inflater.decompress(block, length - len(self.data) + 65536)
            except zlib.error as error:
                raise _Corrupt(f"compressed data is damaged ({error})") from None
            if inflater.eof:
                break
        self.end = len(self.data)

    def u32(self, order: str, count: int = 1) -> tuple[int, ...]:
        self.need(4 * count)
        values = struct.unpack_from(f"{order}{count}I", self.data, self.pos)
        self.pos += 4 * count
        return values


def _room(stream: _Stream, n: int, end: int) -> None:
    """``n`` bytes at the stream's position, inside the parent that ends at ``end``."""
    if stream.pos + n > end:
        raise _Corrupt(f"an element runs past the end of its parent ({end - stream.pos} bytes left, {n} needed)")
    stream.need(n)


class _Walk:
    """scipy's ``VarReader5`` read order, checking what it would trust."""

    def __init__(self, stream: _Stream, order: str) -> None:
        self.s = stream
        self.order = order

    def element(self, end: int) -> tuple[int, int, int]:
        """``read_element``: ``(type, byte count, offset of the data)``; full or small (SDE) format."""
        s = self.s
        _room(s, 8, end)
        (first,) = struct.unpack_from(self.order + "I", s.data, s.pos)
        if first >> 16:  # small data element: type and count in the first 4 bytes, data in the next 4
            count = first >> 16
            if count > 4:
                raise _Corrupt(f"a small data element claims {count} bytes (at most 4)")
            s.pos += 8
            return first & 0xFFFF, count, s.pos - 4
        mdtype, count = s.u32(self.order, 2)
        start = s.pos
        if start + count > end:
            raise _Corrupt(f"an element of {count} bytes runs past its parent (type {mdtype})")
        s.need(count)
        s.pos = min(start + count + (-count % 8), end)
        return mdtype, count, start

    def int32s(self, end: int, max_bytes: int) -> list[int]:
        """``read_into_int32s``: an miINT32/miUINT32 element of at most ``max_bytes``."""
        mdtype, count, start = self.element(end)
        if count > max_bytes:
            raise _Corrupt(f"an int32 element of {count} bytes (at most {max_bytes})")
        if mdtype not in (_MI_INT32, _MI_UINT32):
            raise _Corrupt(f"expected int32 data (dimensions or a name length), got type {mdtype}")
        return list(struct.unpack_from(f"{self.order}{count // 4}i", self.s.data, start))

    def name(self, end: int) -> bytes:
        """``read_int8_string``."""
        mdtype, count, start = self.element(end)
        if mdtype not in (_MI_INT8, _MI_UTF8):
            raise _Corrupt(f"expected an int8 name, got type {mdtype}")
        return bytes(self.s.data[start : start + count])

    def header(self, end: int) -> tuple[int, int, list[int], bytes]:
        """``read_header``: ``(class, flags, dims, name)``."""
        s = self.s
        _room(s, 16, end)
        s.pos += 8  # the array-flags tag, which scipy skips unread
        flags, _ = s.u32(self.order, 2)
        mclass = flags & 0xFF
        if mclass == _OPAQUE:
            return mclass, flags, [], self.name(end)
        dims = self.int32s(end, 128)
        if any(d < 0 for d in dims):
            raise _Corrupt(f"negative dimensions {dims}")
        return mclass, flags, dims, self.name(end)

    def matrix(self, end: int, depth: int) -> None:
        """``read_mi_matrix``: a full miMATRIX tag, then its header and contents."""
        s = self.s
        _room(s, 8, end)
        mdtype, count = s.u32(self.order, 2)
        if mdtype != _MI_MATRIX:
            raise _Corrupt(f"expected a matrix (type 14) inside a cell or struct, got type {mdtype}")
        if count == 0:
            return
        body_end = s.pos + count
        if body_end > end:
            raise _Corrupt(f"a matrix of {count} bytes runs past its parent")
        mclass, flags, dims, _ = self.header(body_end)
        self.contents(mclass, flags, dims, body_end, depth + 1)

    def contents(self, mclass: int, flags: int, dims: list[int], end: int, depth: int) -> None:
        """``array_from_header`` for the classes armo reads."""
        if depth > MAX_DEPTH:
            raise _Corrupt(f"cells or structs nested deeper than {MAX_DEPTH} levels")
        length = 1
        for d in dims:
            length *= d
        room = end - self.s.pos
        if mclass in _NUMERIC:
            for _ in range(2 if flags >> 11 & 1 else 1):  # real, then imaginary part
                mdtype, _, _ = self.element(end)
                if mdtype not in _ITEM_BYTES:
                    raise _Corrupt(f"numeric data of unknown type {mdtype}")
        elif mclass == _CHAR:
            mdtype, count, _ = self.element(end)
            if count == 0 and length > room:  # scipy fills prod(dims) spaces
                raise _Corrupt(f"an empty char array claims {length} characters")
            if count and mdtype not in _ITEM_BYTES:
                raise _Corrupt(f"character data of unknown type {mdtype}")
        elif mclass == _CELL:
            if 8 * length > room:  # every cell holds at least an 8-byte tag
                raise _Corrupt(f"a cell array of dimensions {dims} in {room} bytes")
            for _ in range(length):
                self.matrix(end, depth)
        elif mclass == _STRUCT:
            (name_bytes,) = self.int32s(end, 4) or [0]
            if name_bytes <= 0:
                raise _Corrupt(f"struct field names of length {name_bytes}")
            n_fields = len(self.name(end)) // name_bytes
            if (8 * length * n_fields if n_fields else length) > room:
                raise _Corrupt(f"a struct array of dimensions {dims} with {n_fields} fields in {room} bytes")
            for _ in range(length * n_fields):
                self.matrix(end, depth)
        else:
            what = _CLASS_NAMES.get(mclass, f"an array of unknown class {mclass}")
            raise _Corrupt(f"holds {what}; camera parameters are cells, structs, numbers and text")


def check_mat5(file: Path, data: bytes, variable_names: Sequence[str]) -> None:
    """Raises :class:`CalibrationFileError` naming ``file`` unless ``loadmat(file,
    variable_names=variable_names)`` can read ``data`` (the file's bytes) without crashing.

    Not a v5 file (v4, v7.3/HDF5, text) is refused here too, with what it is.
    """
    if len(data) < 128:
        raise CalibrationFileError(f"{file}: not a MATLAB .mat file ({len(data)} bytes; a v5 file starts with a 128-byte header)")
    if 0 in data[:4]:
        raise CalibrationFileError(f"{file}: a MATLAB v4 file (or not a .mat file); Label3D writes v5 or v7 (save -v7)")
    order = {b"IM": "<", b"MI": ">"}.get(data[126:128])
    if order is None:
        raise CalibrationFileError(f"{file}: not a MATLAB v5 .mat file (bytes 126-127 are {data[126:128]!r}, expected 'IM' or 'MI')")
    (version,) = struct.unpack_from(order + "H", data, 124)
    if version == 0x0200:
        raise CalibrationFileError(f"{file}: a MATLAB v7.3 (HDF5) file, which scipy cannot read; save it with save -v7")
    if version != 0x0100:
        raise CalibrationFileError(f"{file}: unknown MATLAB file version {version:#06x} (expected 0x0100, v5/v7)")
    wanted = list(variable_names)
    pos, where = 128, "byte 128"
    try:
        while pos < len(data) and wanted:
            if pos + 8 > len(data):
                raise _Corrupt(f"{len(data) - pos} stray bytes at the end")
            mdtype, count = struct.unpack_from(order + "2I", data, pos)
            next_pos = pos + 8 + count
            if count == 0 or next_pos > len(data):
                raise _Corrupt(f"a variable of {count} bytes in a file of {len(data)}")
            if mdtype not in (_MI_MATRIX, _MI_COMPRESSED):
                raise _Corrupt(f"expected a matrix or compressed variable, got type {mdtype}")
            stream = _Stream(data, pos + 8, next_pos, inflate=mdtype == _MI_COMPRESSED)
            walk = _Walk(stream, order)
            if mdtype == _MI_COMPRESSED:
                inner_type, inner_count = stream.u32(order, 2)
                if inner_type != _MI_MATRIX:
                    raise _Corrupt(f"expected a matrix inside compressed data, got type {inner_type}")
                end = 8 + min(inner_count, MAX_VARIABLE_BYTES)
            else:
                end = next_pos
            mclass, flags, dims, name = walk.header(end)
            variable = name.decode("latin1")
            if variable in wanted:
                if mdtype == _MI_COMPRESSED and inner_count > MAX_VARIABLE_BYTES:
                    raise _Corrupt(f"variable {variable!r} of {inner_count} bytes is too large for camera parameters")
                where = f"variable {variable!r} (from byte {pos})"
                walk.contents(mclass, flags, dims, end, depth=0)
                wanted.remove(variable)
            pos = next_pos
            where = f"byte {pos}"
    except _Corrupt as error:
        raise CalibrationFileError(f"{file}: a corrupt MATLAB .mat file, {where}: {error}") from None


def load_mat5(file: Path, variable_names: Sequence[str], error: type[ArmoError] = CalibrationFileError, **options: Any) -> dict:
    """``scipy.io.loadmat`` of ``variable_names`` from ``file``, after :func:`check_mat5`; any
    failure of either is ``error`` naming the file (``options`` go to ``loadmat``)."""
    from scipy.io import loadmat

    data = file.read_bytes()
    try:
        check_mat5(file, data, variable_names)
    except CalibrationFileError as refused:
        if error is CalibrationFileError:
            raise
        raise error(str(refused)) from None
    try:
        return loadmat(io.BytesIO(data), variable_names=list(variable_names), **options)
    except Exception as failure:  # scipy raises many types on damaged files (ValueError, OSError, zlib.error...)
        raise error(f"{file}: not a MATLAB .mat file scipy can read: {type(failure).__name__}: {failure}") from None
