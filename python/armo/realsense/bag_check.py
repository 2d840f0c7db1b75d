"""Checks the index of a ROS1 ``.bag`` recording before librealsense opens it.

librealsense (2.57 to 2.59) reads ``.bag`` files with its copy of ROS's ``rosbag`` library,
which trusts the file's lengths and offsets: a record header longer than the file is allocated
and read (minutes, gigabytes); an index entry whose offset lies past the end of its chunk makes
the reader copy from beyond the chunk's buffer when the device is loaded (a segmentation fault,
found by flipping one byte of an index record); an index time far in the future stalls playback.
What it reads before decoding a frame is all outside the compressed chunks, so it is checked
here, record by record, in the order rosbag reads it (ROS bag format 2.0):

1. the version line and the bag header record (``index_pos``, ``conn_count``, ``chunk_count``);
2. at ``index_pos``, ``conn_count`` connection records, then ``chunk_count`` chunk-info records;
3. for each chunk info, the chunk header at ``chunk_pos`` and, after the chunk, one index record
   per connection the chunk info lists.

Every record must lie inside the file, every field inside its record; index entries must name
connections of the file, count what the chunk info counts, point inside the chunk's uncompressed
size and carry times inside the chunk's time range. Chunks stored uncompressed are checked
further: each index entry must point at a whole message record of its connection. The contents
of compressed chunks are not inflated here (that would cost a decode of the file); LZ4 frames
carry a checksum that librealsense verifies, so a damaged chunk is an error it reports.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

from armo.realsense.errors import RecordingFileError

__all__ = ["BAG_MAGIC", "check_bag"]

#: The first line of a ROS bag 2.0 file.
BAG_MAGIC = b"#ROSBAG V2.0\n"
_OP_MESSAGE, _OP_BAG_HEADER, _OP_INDEX, _OP_CHUNK, _OP_CHUNK_INFO, _OP_CONNECTION = 2, 3, 4, 5, 6, 7
_COMPRESSIONS = (b"none", b"lz4", b"bz2")
#: rosbag's header parser refuses fields longer than this (ros::Header::parse).
_MAX_FIELD_BYTES = 1_000_000


class _Corrupt(Exception):
    pass


class _Record:
    """One record: its header fields, and where its data lies in the file (or chunk)."""

    def __init__(self, fields: dict[bytes, bytes], data_start: int, data_len: int) -> None:
        self.fields = fields
        self.data_start = data_start
        self.data_len = data_len
        self.end = data_start + data_len

    def field(self, name: bytes, size: int = 0) -> bytes:
        value = self.fields.get(name)
        if value is None:
            raise _Corrupt(f"a record (op {self.op}) lacks its {name.decode()!r} field")
        if size and len(value) != size:
            raise _Corrupt(f"field {name.decode()!r} has {len(value)} bytes, expected {size}")
        return value

    def u32(self, name: bytes) -> int:
        return struct.unpack("<I", self.field(name, 4))[0]

    def time(self, name: bytes) -> tuple[int, int]:
        return _time(self.field(name, 8), 0)

    @property
    def op(self) -> int:
        value = self.fields.get(b"op", b"")
        return value[0] if len(value) == 1 else -1


def _time(buffer: bytes, at: int) -> tuple[int, int]:
    seconds, nanoseconds = struct.unpack_from("<II", buffer, at)
    if nanoseconds >= 1_000_000_000:
        raise _Corrupt(f"a time of {seconds} s {nanoseconds} ns (nanoseconds must be below 1e9)")
    return seconds, nanoseconds


def _fields(buffer: bytes, what: str) -> dict[bytes, bytes]:
    """``name=value`` fields, each prefixed by its 4-byte length, filling ``buffer`` exactly."""
    fields, at = {}, 0
    while at < len(buffer):
        if at + 4 > len(buffer):
            raise _Corrupt(f"{what} ends inside a field length")
        (length,) = struct.unpack_from("<I", buffer, at)
        if length > len(buffer) - at - 4 or length > _MAX_FIELD_BYTES:
            raise _Corrupt(f"{what} has a field of {length} bytes, {len(buffer) - at - 4} left")
        name, equals, value = buffer[at + 4 : at + 4 + length].partition(b"=")
        if not equals:
            raise _Corrupt(f"{what} has a field without '=' ({name[:20]!r})")
        fields[name] = value
        at += 4 + length
    return fields


def _record(read: "_Reader", at: int, end: int, op: int) -> _Record:
    """The record at ``at`` (before ``end``), which must be of kind ``op``."""
    if at < 0 or at + 4 > end:
        raise _Corrupt(f"a record (op {op}) at byte {at} lies past the end ({end})")
    (header_len,) = struct.unpack("<I", read(at, 4))
    if header_len > end - at - 8:
        raise _Corrupt(f"the record at byte {at} claims a header of {header_len} bytes, {end - at - 8} left")
    fields = _fields(read(at + 4, header_len), f"the record header at byte {at}")
    (data_len,) = struct.unpack("<I", read(at + 4 + header_len, 4))
    data_start = at + 8 + header_len
    if data_len > end - data_start:
        raise _Corrupt(f"the record at byte {at} claims {data_len} bytes of data, {end - data_start} left")
    record = _Record(fields, data_start, data_len)
    if record.op != op:
        raise _Corrupt(f"expected a record of op {op} at byte {at}, found op {record.op}")
    return record


class _Reader:
    """Reads ``(offset, length)`` from an open file or from bytes."""

    def __init__(self, source: "BinaryIO | bytes") -> None:
        self._source = source

    def __call__(self, at: int, length: int) -> bytes:
        if isinstance(self._source, bytes):
            return self._source[at : at + length]
        self._source.seek(at)
        return self._source.read(length)


def check_bag(path: Path) -> None:
    """Raises :class:`RecordingFileError` naming ``path`` unless its bag index is consistent."""
    size = path.stat().st_size
    with open(path, "rb") as file:
        if file.read(len(BAG_MAGIC)) != BAG_MAGIC:
            raise RecordingFileError(f"{str(path)!r}: not a ROS bag 2.0 file (it does not start with '#ROSBAG V2.0')")
        try:
            _check(_Reader(file), size)
        except _Corrupt as error:
            raise RecordingFileError(f"{str(path)!r}: a damaged .bag recording: {error}") from None


def _check(read: _Reader, size: int) -> None:
    header = _record(read, len(BAG_MAGIC), size, _OP_BAG_HEADER)
    index_pos = struct.unpack("<Q", header.field(b"index_pos", 8))[0]
    n_connections, n_chunks = header.u32(b"conn_count"), header.u32(b"chunk_count")
    if index_pos == 0:
        raise _Corrupt("the bag has no index (the recording was not closed); no frames can be found")
    if not header.end <= index_pos < size:
        raise _Corrupt(f"the index starts at byte {index_pos}, outside the file's {size} bytes")
    at, connections = index_pos, set()
    for _ in range(n_connections):
        record = _record(read, at, size, _OP_CONNECTION)
        record.field(b"topic")
        _fields(read(record.data_start, record.data_len), f"the connection header at byte {at}")
        connections.add(record.u32(b"conn"))
        at = record.end
    infos = []
    for _ in range(n_chunks):
        info = _record(read, at, size, _OP_CHUNK_INFO)
        if info.u32(b"ver") != 1:
            raise _Corrupt(f"chunk info at byte {at} has version {info.u32(b'ver')}, expected 1")
        count = info.u32(b"count")
        if info.data_len != 8 * count:
            raise _Corrupt(f"chunk info at byte {at} lists {count} connections in {info.data_len} bytes")
        counts = dict(struct.iter_unpack("<II", read(info.data_start, info.data_len)))
        infos.append((info, counts))
        at = info.end
    for info, counts in infos:
        _check_chunk(read, size, info, counts, connections)


def _check_chunk(read: _Reader, size: int, info: _Record, counts: dict[int, int], connections: set[int]) -> None:
    chunk_pos = struct.unpack("<Q", info.field(b"chunk_pos", 8))[0]
    if chunk_pos >= size:
        raise _Corrupt(f"a chunk at byte {chunk_pos} lies past the end ({size})")
    chunk = _record(read, chunk_pos, size, _OP_CHUNK)
    compression = chunk.field(b"compression")
    if compression not in _COMPRESSIONS:
        raise _Corrupt(f"the chunk at byte {chunk_pos} is compressed with {compression[:20]!r} (rosbag knows none, lz4, bz2)")
    chunk_size = chunk.u32(b"size")
    plain = read(chunk.data_start, chunk.data_len) if compression == b"none" else None
    if plain is not None and len(plain) != chunk_size:
        raise _Corrupt(f"the uncompressed chunk at byte {chunk_pos} holds {len(plain)} bytes, its header says {chunk_size}")
    start, end = info.time(b"start_time"), info.time(b"end_time")
    at, indexed, times = chunk.end, set(), []
    for _ in range(len(counts)):
        index = _record(read, at, size, _OP_INDEX)
        connection, count = index.u32(b"conn"), index.u32(b"count")
        if index.u32(b"ver") != 1 or connection not in connections or connection in indexed or counts.get(connection) != count:
            raise _Corrupt(
                f"the index at byte {at} (connection {connection}, {count} messages) does not match "
                f"its chunk info ({len(connections)} connections, {counts.get(connection)} messages)"
            )
        if index.data_len != 12 * count:
            raise _Corrupt(f"the index at byte {at} lists {count} messages in {index.data_len} bytes")
        entries = read(index.data_start, index.data_len)
        for k in range(count):
            time = _time(entries, 12 * k)
            (offset,) = struct.unpack_from("<I", entries, 12 * k + 8)
            times.append(time)
            if offset + 8 > chunk_size:
                raise _Corrupt(f"the index at byte {at} points at byte {offset} of a chunk of {chunk_size} bytes")
            if plain is not None:
                message = _record(_Reader(plain), offset, chunk_size, _OP_MESSAGE)
                if message.u32(b"conn") != connection:
                    raise _Corrupt(f"the index at byte {at} points at a message of another connection")
        indexed.add(connection)
        at = index.end
    # the chunk info's range is its messages' first and last time; playback runs to its end
    if times and (min(times), max(times)) != (start, end):
        first, last = min(times), max(times)
        raise _Corrupt(
            f"the chunk at byte {chunk_pos} spans {_seconds(start)} to {_seconds(end)} s but its messages "
            f"{_seconds(first)} to {_seconds(last)} s"
        )


def _seconds(time: tuple[int, int]) -> str:
    return f"{time[0]}.{time[1]:09d}"
