"""Reads files that may crash or hang a reader in a child process, for the crash tests and the fuzzer.

One child (:class:`IsolatedReader`) reads file after file, so armo and its readers are imported
once; when it dies or stalls on a file, that file's outcome says so and the next read starts a
new child. A reader fixed to raise costs nothing extra; one that still crashes fails its own test
(or fuzz example) with the signal, instead of taking pytest down.
"""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
from pathlib import Path
from typing import Optional, Sequence

#: The child: reads ``[reader, path]`` lines, answers one JSON line each (after a "started" line).
_CHILD = r"""
import json, sys, warnings
warnings.simplefilter("ignore")
import armo

def read(reader, path):
    if reader == "model":
        armo.BodyModel.load(path)
    elif reader == "model_bytes":
        with open(path, "rb") as file:
            armo.BodyModel.from_bytes(file.read(), path)
    elif reader == "label3d_mat":
        armo.CameraGroup.load(path, image_size_px=(640, 480))
    elif reader == "calibration":
        armo.CameraGroup.load(path)
    elif reader == "keypoints":
        armo.read_keypoints(path)
    elif reader == "recording":
        import armo.realsense.playback_process as playback_process
        from armo.realsense import Recording
        playback_process.STALL_S = float(sys.argv[1])
        with Recording(path) as recording:
            recording.camera_group()
            sum(1 for _ in recording)
    else:
        raise SystemExit(f"unknown reader {reader}")

for line in sys.stdin:
    reader, path = json.loads(line)
    print(json.dumps({"started": True}), flush=True)
    try:
        read(reader, path)
        result = {"outcome": "ok"}
    except Exception as error:
        result = {"outcome": "error", "type": type(error).__name__,
                  "armo": isinstance(error, armo.ArmoError), "message": str(error)[:2000]}
    print(json.dumps(result), flush=True)
"""


def _forward_lines(stream, lines: "queue.Queue[str]") -> None:
    """The child's output lines into ``lines``, then "" at its end."""
    for line in stream:
        lines.put(line)
    lines.put("")


class IsolatedReader:
    """A child process that reads files with armo's readers (``model``, ``model_bytes``,
    ``label3d_mat``, ``calibration``, ``keypoints``, ``recording``).

    :meth:`read` returns ``{"outcome": "ok"}``, ``{"outcome": "error", "type", "armo", "message"}``,
    ``{"outcome": "crash", "returncode"}`` or ``{"outcome": "timeout"}`` (no answer within
    ``timeout_s``; the child is killed). ``stall_s`` is the recording reader's stall limit.
    """

    def __init__(self, *, timeout_s: float = 30.0, stall_s: float = 3.0) -> None:
        self.timeout_s = timeout_s
        self.stall_s = stall_s
        self._child: Optional[subprocess.Popen] = None
        self._lines: "queue.Queue[str]" = queue.Queue()

    def _start(self) -> subprocess.Popen:
        child = subprocess.Popen(
            [sys.executable, "-c", _CHILD, str(self.stall_s)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, bufsize=1,
        )
        self._lines = queue.Queue()
        threading.Thread(target=_forward_lines, args=(child.stdout, self._lines), daemon=True).start()
        return child

    def _answer(self) -> Optional[dict]:
        try:
            line = self._lines.get(timeout=self.timeout_s)
        except queue.Empty:
            return None
        return json.loads(line) if line else {"outcome": "crash"}

    def read(self, reader: str, path: Path) -> dict:
        if self._child is None or self._child.poll() is not None:
            self._child = self._start()
        child = self._child
        try:
            child.stdin.write(json.dumps([reader, str(path)]) + "\n")  # type: ignore[union-attr]
            child.stdin.flush()  # type: ignore[union-attr]
        except BrokenPipeError:
            pass  # it died; the answer below says how
        for _ in range(2):  # "started", then the outcome
            answer = self._answer()
            if answer is None:
                self.close()
                return {"outcome": "timeout"}
            if answer.get("outcome") == "crash":
                code = child.wait()
                self._child = None
                return {"outcome": "crash", "returncode": code}
        return answer

    def close(self) -> None:
        if self._child is not None:
            self._child.kill()
            self._child.wait()
            self._child = None

    def __enter__(self) -> "IsolatedReader":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_isolated(cases: Sequence[tuple[str, str, Path]], *, timeout_s: float = 30.0, stall_s: float = 3.0) -> dict[str, dict]:
    """Each ``(name, reader, path)``'s outcome (see :class:`IsolatedReader`), by name."""
    with IsolatedReader(timeout_s=timeout_s, stall_s=stall_s) as reader:
        return {name: reader.read(kind, path) for name, kind, path in cases}
