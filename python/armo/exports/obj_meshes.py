"""The posed mesh as one Wavefront OBJ file per frame (:func:`to_obj`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from armo.exports._common import ExportWriteError, PathLike, atomic_path, chunks, frame_positions

if TYPE_CHECKING:
    from armo.results.results import Frames, Results

__all__ = ["to_obj", "obj_file_name"]

#: Frames posed at a time (each frame is N x 3 float64).
OBJ_CHUNK_FRAMES = 100


def obj_file_name(frame_number: int) -> str:
    """``frame_000123.obj`` for recording frame 123 (at least 6 digits)."""
    return f"frame_{int(frame_number):06d}.obj"


def to_obj(
    results: "Results",
    folder: PathLike,
    *,
    frames: "Frames" = None,
    chunk_frames: int = OBJ_CHUNK_FRAMES,
) -> list[str]:
    """Writes the posed mesh of each frame as ``<folder>/frame_<recording frame>.obj``.

    Each file holds ``v x y z`` lines (metres, world frame, 17 significant digits) and
    ``f a b c`` lines (1-based vertex indices, counter-clockwise seen from outside). A whole
    session is large (about 170 kB per frame for the default mouse): pass ``frames`` to write a
    range.

    Args:
        results: the fitted results.
        folder: the output folder (created if absent; files of the same frames are replaced).
        frames: positions ``0..T-1`` to write (default all).
        chunk_frames: frames posed at a time.

    Returns:
        the paths written, in frame order.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ExportWriteError(f"cannot write OBJ files into {os.fspath(folder)}: it is a file, not a folder")
    positions = frame_positions(results, frames)
    faces = np.asarray(results.model.faces, dtype=np.int64) + 1
    face_text = "\n".join(f"f {a} {b} {c}" for a, b, c in faces) + "\n"
    frame_numbers = np.asarray(results.frame_indices)
    written: list[str] = []
    for piece in chunks(positions, chunk_frames):
        vertices = results.vertices(piece)
        for position, frame_vertices in zip(piece, vertices):
            frame_number = int(frame_numbers[position])
            path = folder / obj_file_name(frame_number)
            lines = np.char.mod("%.17g", frame_vertices)
            vertex_text = "\n".join("v " + " ".join(row) for row in lines) + "\n"
            with atomic_path(path) as tmp:
                with open(tmp, "w") as out:
                    out.write(f"# armo posed mesh, recording frame {frame_number}; metres, world frame\n")
                    out.write(f"o mouse_frame_{frame_number:06d}\n")
                    out.write(vertex_text)
                    out.write(face_text)
            written.append(os.fspath(path))
    return written
