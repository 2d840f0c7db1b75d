"""librealsense in a child process, so that a damaged recording is an error, not a dead interpreter.

librealsense 2.57–2.59 trusts what a recording holds. In a ``.db3``, an extrinsics message with
8 rotation values instead of 9 makes ``load_device`` read out of bounds and crash; a missing
option value, or its topic renamed by one byte, makes it spin forever
(``.bag`` indexes are checked beforehand by :mod:`.bag_check`; non-UTF-8 ``.db3`` topic names by
``recording``). Validating every message as librealsense parses it would mean reimplementing its
readers, so the reading happens in :mod:`._playback_worker`, a child process, and
:class:`PlaybackProcess` turns what can go wrong there into :class:`RecordingFileError` naming
the file:

- the child ends without finishing (a signal such as SIGSEGV): the message says which signal and
  after which frame;
- the child sends nothing for :data:`STALL_S` seconds: it is killed, and the message says so;
- librealsense raises (a file it rejects cleanly): the child reports the message (kind ``error``).

A reader thread moves the child's messages into a bounded queue; when the consumer is slow the
queue fills, the pipe fills, and the child's non-real-time playback waits, so no frame is
dropped. Cost, measured on the 2-core build machine: 0.1–0.2 s to start the child, once to
describe a recording and once per pass over its frames; one more copy of each frame, through the
pipe: 150 frame sets of 848×480 depth and two infrared images (1.6 MB each) took 1.5 s a pass
instead of 1.1 s in-process.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import IO, Any, Optional

from armo.realsense._import import pyrealsense2_version
from armo.realsense._playback_worker import PYREALSENSE2_FOLDER_VARIABLE, QUEUE_FRAMES
from armo.realsense.errors import RecordingFileError

__all__ = ["PlaybackProcess", "STALL_S"]

#: Seconds without a message from the child after which it is taken to hang and is killed.
#: Opening a recording and decoding a frame take milliseconds to a few seconds.
STALL_S = 30.0
_WORKER = Path(__file__).with_name("_playback_worker.py")
_MAX_HEADER_BYTES = 1 << 20


def _read_exactly(stream: IO[bytes], n: int) -> Optional[bytes]:
    data = stream.read(n)
    return data if len(data) == n else None


def _child_environment() -> dict[str, str]:
    """This environment, naming the folder this interpreter imported pyrealsense2 from (it may
    come from a ``sys.path`` entry added at run time); the worker looks there if it must."""
    env = dict(os.environ)
    location = getattr(sys.modules.get("pyrealsense2"), "__file__", None)
    if location:
        env[PYREALSENSE2_FOLDER_VARIABLE] = str(Path(location).resolve().parent.parent)
    return env


def _widen_pipe(stream: Optional[IO[bytes]]) -> None:
    """A 1 MiB pipe on Linux (64 KiB by default): a frame crosses in one piece, not sixteen."""
    try:
        import fcntl

        fcntl.fcntl(stream.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), 1 << 20)  # type: ignore[union-attr]
    except (ImportError, OSError, AttributeError):
        pass  # other systems, or a limit below 1 MiB: the default pipe works, more slowly


class PlaybackProcess:
    """One child running ``mode`` ("describe" or "play") on ``path``; :meth:`next` yields its messages."""

    def __init__(self, path: Path, mode: str) -> None:
        self.path = path
        self.last_frame: Optional[str] = None
        self._stderr = tempfile.TemporaryFile()
        try:
            # -P: the worker's folder (armo/realsense) must not shadow modules of the standard library
            self._process = subprocess.Popen(
                [sys.executable, "-P", str(_WORKER), mode, str(path)],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=self._stderr,
                env=_child_environment(),
            )
        except OSError as error:
            self._stderr.close()
            raise RecordingFileError(f"{str(path)!r}: cannot start the process that reads recordings ({error})") from None
        _widen_pipe(self._process.stdout)
        self._messages: "queue.Queue[Optional[tuple[dict, bytes]]]" = queue.Queue(maxsize=QUEUE_FRAMES)
        self._stopping = threading.Event()
        self._reader = threading.Thread(target=self._read, name="armo-realsense-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        stream = self._process.stdout
        assert stream is not None
        message: Optional[tuple[dict, bytes]] = None
        try:
            while not self._stopping.is_set():
                message = self._read_message(stream)
                self._put(message)
                if message is None:
                    return
        except (OSError, ValueError):  # the pipe was closed by close(), or garbage came through it
            pass
        self._put(None)

    @staticmethod
    def _read_message(stream: IO[bytes]) -> Optional[tuple[dict, bytes]]:
        head = _read_exactly(stream, 4)
        if head is None:
            return None
        (n_text,) = struct.unpack("<I", head)
        if n_text > _MAX_HEADER_BYTES:
            return None
        text = _read_exactly(stream, n_text + 4)
        if text is None:
            return None
        (n_payload,) = struct.unpack("<I", text[-4:])
        payload = _read_exactly(stream, n_payload)
        if payload is None:
            return None
        header = json.loads(text[:-4])
        return (header, payload) if isinstance(header, dict) else None

    def _put(self, item: Optional[tuple[dict, bytes]]) -> None:
        while not self._stopping.is_set():
            try:
                self._messages.put(item, timeout=0.05)
                return
            except queue.Full:
                continue

    def next(self) -> tuple[dict, bytes]:
        """The child's next message ``(header, payload)``; :class:`RecordingFileError` if it
        crashed or stalled (``error`` messages are returned, for the caller to word)."""
        try:
            message = self._messages.get(timeout=STALL_S)
        except queue.Empty:
            self.close()
            raise RecordingFileError(
                f"{str(self.path)!r}: librealsense {pyrealsense2_version()} sent nothing for {STALL_S:g} s "
                f"{self._where()}; the recording is probably damaged (its reader was stopped)"
            ) from None
        if message is None:
            raise RecordingFileError(
                f"{str(self.path)!r}: librealsense {pyrealsense2_version()} crashed ({self._exit_status()}) "
                f"{self._where()}; the recording is damaged{self._stderr_tail()}"
            )
        header = message[0]
        if header.get("kind") == "frame":
            self.last_frame = f"{header.get('stream_kind')} frame {header.get('frame_number')}"
        return message

    def _where(self) -> str:
        return f"after {self.last_frame}" if self.last_frame else "while opening it"

    def _exit_status(self) -> str:
        try:
            code = self._process.wait(timeout=STALL_S)
        except subprocess.TimeoutExpired:
            self.close()
            return "its output ended but it did not exit"
        if code < 0:
            try:
                return f"signal {signal.Signals(-code).name}"
            except ValueError:
                return f"signal {-code}"
        return f"exit status {code}"

    def _stderr_tail(self) -> str:
        try:
            self._stderr.seek(0)
            text = self._stderr.read()[-400:].decode("utf-8", errors="replace").strip()
        except (OSError, ValueError):
            return ""
        return f"; it printed: {text}" if text else ""

    def close(self) -> None:
        """Stops the child (if it still runs) and the reader thread."""
        self._stopping.set()
        if self._process.poll() is None:
            self._process.kill()
        try:
            self._process.wait(timeout=STALL_S)
        except subprocess.TimeoutExpired:
            pass
        self._reader.join(timeout=5)
        for stream in (self._process.stdout, self._stderr):
            try:
                if stream is not None:
                    stream.close()
            except OSError:
                pass

    def __enter__(self) -> "PlaybackProcess":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
