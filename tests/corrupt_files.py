"""Damaged copies of genuine files, one damage each, for the reader crash tests and the fuzzer.

Each builder starts from a file its tool wrote (scipy's ``savemat``, librealsense's recorder) and
changes what the reader it feeds trusts, found by fuzzing: the change is located by the file's
structure, not by a fixed offset, so it survives a rewrite of the seed.
"""

from __future__ import annotations

import io
import shutil
import sqlite3
import struct
import zlib
from pathlib import Path
from typing import Callable

import numpy as np


# --------------------------------------------------------------------------- MATLAB v5 (.mat)
def label3d_mat(*, compress: bool = False, n_cameras: int = 2) -> bytes:
    """A Label3D ``params``/``camnames`` file as scipy writes it (see test_calibration_files)."""
    import scipy.io

    camera = {"K": np.eye(3), "RDistort": np.zeros((1, 3)), "TDistort": np.zeros((1, 2)), "r": np.eye(3), "t": np.zeros((1, 3))}
    params = np.empty((n_cameras, 1), dtype=object)
    for i in range(n_cameras):
        params[i, 0] = dict(camera)
    names = np.empty((1, n_cameras), dtype=object)
    names[0, :] = [f"Camera{i + 1}" for i in range(n_cameras)]
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, {"params": params, "camnames": names}, do_compression=compress)
    return buffer.getvalue()


def replace_first(data: bytes, old: bytes, new: bytes) -> bytes:
    """``data`` with the first ``old`` replaced by ``new`` (same length); ``old`` must occur."""
    at = data.index(old)
    assert len(new) == len(old)
    return data[:at] + new + data[at + len(old) :]


def _tag(mdtype: int, count: int) -> bytes:
    return struct.pack("<II", mdtype, count)


def _dims(*dims: int) -> bytes:
    return _tag(5, 4 * len(dims)) + struct.pack(f"<{len(dims)}i", *dims) + b"\0" * (-4 * len(dims) % 8)


def mat_double_of_unknown_type(type_code: int) -> bytes:
    """camera 1's K (the first 3×3 double) tagged with ``type_code`` instead of miDOUBLE (9)."""
    return replace_first(label3d_mat(), _tag(9, 72), _tag(type_code, 72))


def mat_cell_of_huge_dims() -> bytes:
    """``params`` (a 2×1 cell) claiming 2**31 - 8 cells."""
    return replace_first(label3d_mat(), _dims(2, 1), _dims(2**31 - 8, 1))


def mat_struct_of_huge_dims() -> bytes:
    """camera 1's struct (1×1) claiming 2**27 + 1 elements of 5 fields each."""
    return replace_first(label3d_mat(), _dims(1, 1), _dims(2**27 + 1, 1))


def mat_field_names_of_length_zero() -> bytes:
    """A struct whose field-name length (a small int32 element) is 0: scipy divides by it."""
    data = label3d_mat()
    small_int32 = struct.pack("<HH", 5, 4)  # small data element: type miINT32, 4 bytes
    at = data.index(small_int32)
    return data[: at + 4] + struct.pack("<i", 0) + data[at + 8 :]


def mat_name_of_2_gib() -> bytes:
    """The variable name ``params`` claiming 2**31 - 16 bytes: scipy allocates them first."""
    return replace_first(label3d_mat(), _tag(1, 6) + b"params", _tag(1, 2**31 - 16) + b"params")


def mat_damaged_deflate() -> bytes:
    """A compressed file whose deflate stream is overwritten in the middle: zlib.error."""
    data = bytearray(label3d_mat(compress=True))
    middle = 128 + 8 + 40
    data[middle : middle + 16] = b"\xff" * 16
    return bytes(data)


def mat_nested_cells(depth: int) -> bytes:
    """``params``: a 1×1 cell in a 1×1 cell ... ``depth`` deep around an empty matrix, compressed
    (kilobytes on disk, 48 bytes a level inflated); scipy recurses in C once per level."""
    flags_and_dims = _tag(6, 8) + struct.pack("<II", 1, 0) + _dims(1, 1)  # mxCELL_CLASS, 1×1
    level = flags_and_dims + _tag(1, 0)  # an unnamed cell
    parts, inner_bytes = [_tag(14, 0)], 8
    for _ in range(depth):  # from the bottom up: each level's byte count covers those below
        parts.append(_tag(14, len(level) + inner_bytes) + level)
        inner_bytes += 8 + len(level)
    top = flags_and_dims + _tag(1, 6) + b"params\0\0"
    matrix = _tag(14, len(top) + inner_bytes) + top + b"".join(reversed(parts))
    compressed = zlib.compress(matrix, 9)
    return label3d_mat()[:128] + _tag(15, len(compressed)) + compressed


# --------------------------------------------------------------------------- ROS bag (.bag)
def bag_records(data: bytes) -> list[tuple[int, int, dict[bytes, bytes], int, int]]:
    """Top-level records of a bag: ``(offset, header length, fields, data offset, data length)``;
    chunks are not entered."""
    records, at = [], 13
    while at + 4 <= len(data):
        (header_len,) = struct.unpack_from("<I", data, at)
        fields, f = {}, at + 4
        while f < at + 4 + header_len:
            (n,) = struct.unpack_from("<I", data, f)
            name, _, value = data[f + 4 : f + 4 + n].partition(b"=")
            fields[name] = value
            f += 4 + n
        (data_len,) = struct.unpack_from("<I", data, at + 4 + header_len)
        records.append((at, header_len, fields, at + 8 + header_len, data_len))
        at += 8 + header_len + data_len
    return records


def _op(records: list, op: int) -> list:
    return [r for r in records if r[2].get(b"op") == bytes([op])]


def _patched(data: bytes, at: int, value: bytes) -> bytes:
    return data[:at] + value + data[at + len(value) :]


def bag_index_past_its_chunk(data: bytes) -> bytes:
    """The first index entry's offset moved past the end of the uncompressed chunk."""
    records = bag_records(data)
    chunk = _op(records, 5)[0]
    (size,) = struct.unpack("<I", chunk[2][b"size"])
    index = _op(records, 4)[0]
    return _patched(data, index[3] + 8, struct.pack("<I", size + 0x14000000))


def bag_connection_header_of_3_gib(data: bytes) -> bytes:
    """A connection record whose header length claims 3.3 GiB."""
    connection = _op(bag_records(data), 7)[-1]
    return _patched(data, connection[0], struct.pack("<I", 0xC4000000 + connection[1]))


def bag_connection_data_of_3_gib(data: bytes) -> bytes:
    """A connection record whose data length claims 3.3 GiB."""
    connection = _op(bag_records(data), 7)[-1]
    return _patched(data, connection[3] - 4, struct.pack("<I", 0xCF000000 + connection[4]))


# --------------------------------------------------------------------------- rosbag2 (.db3)
def db3_copy(seed: Path, path: Path, edit: Callable[[sqlite3.Connection], None]) -> Path:
    """A copy of ``seed`` at ``path`` with ``edit`` applied to its SQLite tables."""
    shutil.copy(seed, path)
    connection = sqlite3.connect(path)
    try:
        edit(connection)
        connection.commit()
    finally:
        connection.close()
    return path


def cdr_string(text: str) -> bytes:
    """A ``std_msgs/String`` as rosbag2 stores it: CDR encapsulation, length, text, NUL."""
    raw = text.encode("utf-8") + b"\0"
    return b"\x00\x01\x00\x00" + struct.pack("<I", len(raw)) + raw


def db3_extrinsics_of_8_values(connection: sqlite3.Connection) -> None:
    """The depth stream's ``tf/ref_1`` message with a rotation of 8 values instead of 9."""
    (topic,) = connection.execute("SELECT id FROM topics WHERE name LIKE '%/Depth_0/tf/ref_%'").fetchone()
    message = cdr_string("rotation=1,0,0,0,1,0,0,0;translation=0,0,0")
    connection.execute("UPDATE messages SET data = ? WHERE topic_id = ?", (message, topic))


def db3_topic_of_another_name(connection: sqlite3.Connection) -> None:
    """An option's topic renamed to one librealsense does not expect (valid UTF-8)."""
    connection.execute(
        "UPDATE topics SET name = '/device_0/sensor_0/opxion/Depth_Units/value' WHERE name LIKE '%/option/Depth_Units/value'"
    )


def db3_topic_not_utf8(connection: sqlite3.Connection) -> None:
    """An option's topic name with a byte that is not UTF-8."""
    connection.execute(
        "UPDATE topics SET name = CAST(X'2f6465766963655fff' AS TEXT) || substr(name, 10) WHERE name LIKE '%/option/Depth_Units/value'"
    )
