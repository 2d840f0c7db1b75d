"""A synthetic session for the benchmarks, cached under /tmp so that reruns are fast.

``load_session(n_frames, seed)`` returns a :class:`CachedSession` with the attributes of
``armo.synth.SyntheticSession`` that the benchmarks use (model, cameras, keypoints, points,
detection_kinds, truth, truth_joints, truth_keypoints, truth_vertices). The first call generates
the session with ``armo.synth.make_session`` (slow with the NumPy rasterizer) and saves it.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import armo
import armo.synth

CACHE_DIR = Path("/tmp/armo_bench_sessions")


@dataclass(frozen=True, eq=False)
class CachedSession:
    model: armo.BodyModel
    cameras: armo.CameraGroup
    keypoints: np.ndarray  # (T, C, K, 3) x px, y px, confidence
    detection_kinds: np.ndarray  # (T, C, K) index into armo.synth.DETECTION_KINDS
    points: tuple[np.ndarray, ...]  # T arrays (P, 3), metres
    point_labels: tuple[np.ndarray, ...]
    truth: armo.Params
    truth_joints: np.ndarray  # (T, J, 3), metres
    truth_keypoints: np.ndarray  # (T, K, 3), metres
    seed: int
    generation_s: float

    @property
    def n_frames(self) -> int:
        return self.truth.n_frames

    def truth_vertices(self, frames: slice) -> np.ndarray:
        """(t, N, 3) true vertices of ``frames`` (a slice), metres."""
        return self.model.pose(self.truth.frames(frames.start, frames.stop), joints=False, keypoints=False).vertices


def _cache_path(n_frames: int, seed: int) -> Path:
    return CACHE_DIR / f"session_T{n_frames}_seed{seed}.npz"


def _save(path: Path, session: Any, generation_s: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    counts = np.array([len(p) for p in session.points])
    np.savez_compressed(
        path,
        keypoints=session.keypoints,
        detection_kinds=session.detection_kinds,
        points=np.concatenate(session.points),
        point_labels=np.concatenate(session.point_labels),
        point_counts=counts,
        bone_scales=session.truth.bone_scales,
        rotvecs=session.truth.rotvecs,
        translations=session.truth.translations,
        scale=session.truth.scale,
        truth_joints=session.truth_joints,
        truth_keypoints=session.truth_keypoints,
        cameras_json=json.dumps(session.cameras.to_dict()),
        seed=session.seed,
        generation_s=generation_s,
    )


def _split(flat: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(np.split(flat, np.cumsum(counts)[:-1]))


def load_session(n_frames: int = 600, seed: int = 1, *, verbose: bool = True) -> CachedSession:
    """The synthetic session (``make_session(n_frames, seed)`` with default options), cached."""
    path = _cache_path(n_frames, seed)
    if not path.exists():
        if verbose:
            print(f"generating a {n_frames}-frame synthetic session (seed {seed}); cached at {path}", flush=True)
        start = time.perf_counter()
        session = armo.synth.make_session(n_frames=n_frames, seed=seed)
        _save(path, session, time.perf_counter() - start)
    data = np.load(path)
    counts = data["point_counts"]
    return CachedSession(
        model=armo.BodyModel.load(),
        cameras=armo.CameraGroup.from_dict(json.loads(str(data["cameras_json"]))),
        keypoints=data["keypoints"],
        detection_kinds=data["detection_kinds"],
        points=_split(data["points"], counts),
        point_labels=_split(data["point_labels"], counts),
        truth=armo.Params(data["bone_scales"], data["rotvecs"], data["translations"], float(data["scale"])),
        truth_joints=data["truth_joints"],
        truth_keypoints=data["truth_keypoints"],
        seed=int(data["seed"]),
        generation_s=float(data["generation_s"]),
    )


if __name__ == "__main__":
    import sys

    s = load_session(int(sys.argv[1]) if len(sys.argv) > 1 else 600, int(sys.argv[2]) if len(sys.argv) > 2 else 1)
    print(f"T={s.n_frames}, generated in {s.generation_s:.0f} s, ~{np.mean([len(p) for p in s.points]):.0f} points/frame")
