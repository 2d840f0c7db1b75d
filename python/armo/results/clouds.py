"""The point clouds a result was fitted to, frame by frame: :func:`fitted_clouds`.

Results stores do not copy the clouds (they are the bulk of a session's data); reports and
viewers read them from the cloud file, matched to the fitted frames by frame number.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Optional, Sequence, Union

import numpy as np

if TYPE_CHECKING:
    from armo.results.results import Results

__all__ = ["CloudSource", "fitted_clouds", "session_cloud_file"]

#: Where the clouds are: None (the session's cloud file, when the store names its session), a
#: cloud file, or one (P_t, 3) array per fitted frame.
CloudSource = Union[None, str, "os.PathLike[str]", Sequence[np.ndarray]]

#: Reads the clouds of fitted frames at positions (0..T-1) → one (P, 3) array each, metres, world.
CloudReader = Callable[[np.ndarray], list]


def session_cloud_file(results: "Results") -> tuple[Optional[Path], str]:
    """The cloud file named by the session the results were fitted from, or None and why not."""
    session_path = results.metadata.get("session")
    if not session_path:
        return None, "none were given and the results name no session file"
    from armo.session import Session, SessionError

    try:
        session = Session.load(session_path)
    except (SessionError, OSError) as error:
        return None, f"none were given and the results' session file could not be read: {error}"
    if session.cloud_file is None:
        return None, f"the session {session_path} names no point-cloud file"
    if not session.cloud_file.is_file():
        return None, f"the session's point-cloud file {session.cloud_file} does not exist"
    return session.cloud_file, ""


def fitted_clouds(results: "Results", clouds: CloudSource = None) -> Optional[CloudReader]:
    """A reader of the clouds of ``results``' frames, or None when there are none to be had.

    Args:
        clouds: None (the cloud file of the session in ``results.metadata["session"]``; None is
            returned when the store names no session, or its session has no cloud file), a cloud
            file (docs/cloud-file.md), or a sequence of T arrays (P_t, 3), one per fitted frame.

    Raises:
        CloudFileError: the cloud file lacks some fitted frames (they are listed).
        ValueError: a sequence whose length is not the number of fitted frames.
    """
    if clouds is not None and not isinstance(clouds, (str, os.PathLike)):
        arrays = [np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in clouds]
        if len(arrays) != results.n_frames:
            raise ValueError(f"clouds holds {len(arrays)} arrays for {results.n_frames} fitted frames")
        return lambda positions: [arrays[int(p)] for p in positions]
    path = Path(clouds) if clouds is not None else session_cloud_file(results)[0]
    if path is None:
        return None
    from armo.point_clouds.cloud_file import CloudFile

    file = CloudFile(path)
    file_positions = file.frame_positions(results.frame_indices)
    return lambda positions: file.read_frames(file_positions[np.asarray(positions, dtype=np.int64)])
