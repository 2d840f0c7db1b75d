"""What every exporter shares: errors, optional imports, atomic writes, frame chunks, fps."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Iterator, Optional, Union

import numpy as np

from armo import errors
from armo.errors import ArmoError
from armo import optional

if TYPE_CHECKING:
    from armo.results.results import Frames, Results

PathLike = Union[str, "os.PathLike[str]"]

#: Frames read from the results at a time by the exporters that stream (CSV, NWB, glTF, OBJ).
CHUNK_FRAMES = 1000

#: Where armo's optional export dependencies come from.
INSTALL_HINT = optional.INSTALL_IO


class ExportError(ArmoError):
    """An export that cannot be made: bad arguments, results it cannot represent."""


class ExportWriteError(ExportError, OSError):
    """The output path cannot be written (the message names the path)."""


class MissingDependencyError(ExportError, errors.MissingDependencyError):
    """An optional package an exporter needs is not installed (the message says how to install it)."""


def require(module: str, fmt: str) -> ModuleType:
    """Imports ``module`` for the ``fmt`` exporter, or says how to install it."""
    return optional.require(module, f"exporting {fmt}", MissingDependencyError)


def frame_positions(results: "Results", frames: "Frames") -> np.ndarray:
    """Positions ``0..T-1`` of ``frames`` (all when None), as int64."""
    from armo.results.results import frame_positions as _positions

    return _positions(frames, results.n_frames)


def chunks(positions: np.ndarray, size: int = CHUNK_FRAMES) -> Iterator[np.ndarray]:
    """``positions`` in consecutive pieces of at most ``size``."""
    size = max(1, int(size))
    for start in range(0, len(positions), size):
        yield positions[start : start + size]


def resolve_fps(results: "Results", fps: Optional[float], fmt: str, *, required: bool) -> Optional[float]:
    """``fps`` if given, else the results' own; an :class:`ExportError` when neither is known
    and ``fmt`` needs one."""
    value = results.fps if fps is None else fps
    if value is None:
        if required:
            raise ExportError(
                f"exporting {fmt} needs the recording's frame rate, which these results do not hold; "
                "pass fps=<frames per second>"
            )
        return None
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ExportError(f"fps must be a positive number of frames per second, got {value}")
    return value


def check_increasing(results: "Results", positions: np.ndarray, fmt: str) -> np.ndarray:
    """Recording frame numbers of ``positions``, which must be strictly increasing in time."""
    frame_numbers = np.asarray(results.frame_indices)[positions]
    if len(frame_numbers) > 1 and np.any(np.diff(frame_numbers) <= 0):
        raise ExportError(f"exporting {fmt} needs frames in increasing recording order without repeats")
    return frame_numbers


def _write_error(path: Path, error: OSError) -> ExportWriteError:
    reason = error.strerror or str(error)
    return ExportWriteError(f"cannot write {os.fspath(path)}: {reason}")


def make_parent(path: Path) -> None:
    """Creates the folder ``path`` goes in, or raises :class:`ExportWriteError` naming ``path``."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ExportWriteError(
            f"cannot write {os.fspath(path)}: its folder {os.fspath(path.parent)} cannot be created "
            f"({error.strerror or error})"
        ) from error


@contextlib.contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """Yields a temporary path beside ``path``; on success it replaces ``path`` (``os.replace``),
    on failure it is removed, so an export never leaves a half-written file.

    Creates the parent folders. OS errors become :class:`ExportWriteError` naming ``path``.
    """
    target = Path(path)
    if target.is_dir():
        raise ExportWriteError(f"cannot write {os.fspath(target)}: it is a folder")
    make_parent(target)
    tmp = target.with_name(target.stem + ".tmp" + target.suffix)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException as error:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(error, OSError) and not isinstance(error, ArmoError):
            raise _write_error(target, error) from error
        raise
