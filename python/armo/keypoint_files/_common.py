"""Helpers shared by the readers: optional imports, choosing an animal, frame numbers."""

from __future__ import annotations

import re
from pathlib import Path
from types import ModuleType
from typing import Optional, Sequence, Union

import numpy as np

from armo.errors import KeypointFileError
from armo import optional

Individual = Union[str, int, None]

INSTALL_HINT = optional.INSTALL_IO


def require(module: str, what: str) -> ModuleType:
    """Imports an optional dependency, or says how to install it."""
    return optional.require(module, f"reading {what}", KeypointFileError)


def choose_individual(path: Path, available: Sequence[str], individual: Individual, kind: str = "animals") -> int:
    """Index into ``available`` of the animal asked for (by name or index).

    A single-animal file (one entry) needs no ``individual``; one with several needs it.
    """
    listed = ", ".join(repr(a) for a in available)
    if individual is None:
        if len(available) == 1:
            return 0
        raise KeypointFileError(
            f"{path}: the file holds {len(available)} {kind} ({listed}); choose one with "
            f"individual=<name or index>"
        )
    if isinstance(individual, (bool, np.bool_)):
        raise KeypointFileError(f"{path}: individual must be a name or an index, got {individual!r}")
    if isinstance(individual, (int, np.integer)):
        i = int(individual)
        if -len(available) <= i < len(available):
            return i % len(available)
        raise KeypointFileError(
            f"{path}: individual index {i} is out of range; the file holds {len(available)} {kind} ({listed})"
        )
    if isinstance(individual, str):
        if individual in available:
            return list(available).index(individual)
        raise KeypointFileError(f"{path}: no {kind[:-1] if kind.endswith('s') else kind} named {individual!r}; the file holds {listed}")
    raise KeypointFileError(f"{path}: individual must be a name or an index, got {individual!r}")


_TRAILING_NUMBER = re.compile(r"(\d+)\D*$")


class NotStreamable(Exception):
    """A file that cannot be read in pieces of rows (the reader then reads it whole)."""


def frames_from_image_names(names: Sequence[str]) -> Optional[np.ndarray]:
    """Frame numbers from image file names (``img0042.png`` → 42), or None when any does not
    parse or two give the same number."""
    frames = []
    for name in names:
        stem = Path(str(name).replace("\\", "/")).stem
        match = _TRAILING_NUMBER.search(stem)
        if match is None:
            return None
        frames.append(int(match.group(1)))
    array = np.asarray(frames, dtype=np.int64)
    if len(np.unique(array)) != len(array):
        return None
    return array


def integer_frames(path: Path, index: Sequence[object]) -> Optional[np.ndarray]:
    """The row index as frame numbers when every entry is a whole number, else None."""
    values = np.asarray(list(index), dtype=object)
    out = np.empty(len(values), dtype=np.int64)
    for i, v in enumerate(values):
        if isinstance(v, (bool, np.bool_)):
            return None
        if isinstance(v, (int, np.integer)):
            out[i] = int(v)
            continue
        if isinstance(v, (float, np.floating)):
            if not np.isfinite(v):
                raise KeypointFileError(f"{path}: row {i} has frame index {v}")
            if v != round(v):
                return None
            out[i] = int(v)
            continue
        if isinstance(v, str) and v.strip().lstrip("-").isdigit():
            out[i] = int(v.strip())
            continue
        return None
    return out
