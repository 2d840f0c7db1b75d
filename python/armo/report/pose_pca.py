"""Principal components of posture: PCA of the joint positions in the root's frame.

Posture, not place or heading: each frame's joints are first expressed in the root joint's
frame, with the fitted root translation γ and root rotation θ_root removed,

    q^t_j = exp(θ^t_root)ᵀ (x^t_j − x^t_root)        (metres)

Since the root's world rotation is exp(θ_root) exp(θ*_root), undoing exp(θ_root) alone leaves the
root at its rest orientation, so q has the model frame's axes (+x towards the nose, +y to the
animal's left, +z up for the default mouse) and equals the joints of the same pose with
θ_root = 0 and γ = 0. The tail joints (names containing "tail") are left out: the tail moves
freely and would dominate the variance. The root itself stays in (always at 0) so that poses
can be drawn as whole skeletons.

The flattened postures Q (T × 3J') are centred, ``Q − μ = S Vᵀ``: the rows of ``Vᵀ`` are the
components (unit vectors, largest variance first, ``eigh`` of the covariance), S the scores
(metres) and ``var(S_i) / Σ var`` the explained variance ratio, which sums to 1 over all 3J'
components. Each component's sign makes its largest entry positive, so reports are reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from armo.errors import ShapeError

__all__ = ["PosePCA", "fit_pose_pca", "joints_in_root_frame", "posture_joints", "rotation_matrices"]


def rotation_matrices(rotvecs: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations of axis-angle vectors (..., 3), radians (Rodrigues' formula)."""
    rotvecs = np.asarray(rotvecs, dtype=np.float64)
    angle = np.linalg.norm(rotvecs, axis=-1)[..., None, None]
    # Near 0 the unit axis is undefined but sin(θ)/θ → 1 and (1 − cos θ)/θ² → 1/2.
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    x, y, z = rotvecs[..., 0], rotvecs[..., 1], rotvecs[..., 2]
    zero = np.zeros_like(x)
    cross = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    return np.eye(3) + a * cross + b * (cross @ cross)


def joints_in_root_frame(joints_m: np.ndarray, root_rotvecs: np.ndarray, root_index: int = 0) -> np.ndarray:
    """Joints with the root's translation and fitted rotation removed (see the module docs).

    Args:
        joints_m: (T, J, 3) float64, metres, world frame.
        root_rotvecs: (T, 3) float64, radians: the root's θ (relative to its rest rotation).
        root_index: the root joint.

    Returns:
        (T, J, 3) float64, metres, root frame at rest orientation (the model frame's axes).
    """
    joints_m = np.asarray(joints_m, dtype=np.float64)
    root_rotvecs = np.asarray(root_rotvecs, dtype=np.float64)
    if joints_m.ndim != 3 or joints_m.shape[2] != 3 or root_rotvecs.shape != (joints_m.shape[0], 3):
        raise ShapeError(f"joints_m (T, J, 3) and root_rotvecs (T, 3) needed, got {joints_m.shape} and {root_rotvecs.shape}")
    relative = joints_m - joints_m[:, root_index : root_index + 1]
    # qᵀ = (x − x_root)ᵀ R for each frame: the transpose of R applied to every joint.
    return np.einsum("tji,tik->tjk", relative, rotation_matrices(root_rotvecs))


def posture_joints(joint_names: Sequence[str]) -> np.ndarray:
    """Indices of the joints a posture PCA uses: every joint whose name does not contain "tail"."""
    return np.array([j for j, name in enumerate(joint_names) if "tail" not in name.lower()], dtype=np.int64)


@dataclass(frozen=True)
class PosePCA:
    """Principal components of posture (see the module docs).

    Attributes:
        joint_names: (J',) the joints used (tail left out), root first.
        joint_indices: (J',) their indices in the model.
        parents: (J',) parent of each joint within ``joint_indices`` (-1 for the root), for drawing.
        frame_positions: (T',) positions of the frames the PCA was computed on.
        mean_m: (J', 3) float64, metres, root frame: the mean posture μ.
        components: (M, J', 3) float64, unit vectors (flattened, orthonormal), M = 3J'.
        explained_variance_m2: (M,) float64, m²: variance of each component's scores.
        explained_variance_ratio: (M,) float64, sums to 1.
        scores_m: (T', M) float64, metres: each frame's coordinates along the components.
    """

    joint_names: tuple[str, ...]
    joint_indices: np.ndarray
    parents: np.ndarray
    frame_positions: np.ndarray
    mean_m: np.ndarray
    components: np.ndarray
    explained_variance_m2: np.ndarray
    explained_variance_ratio: np.ndarray
    scores_m: np.ndarray

    @property
    def standard_deviations_m(self) -> np.ndarray:
        """(M,) float64, metres: standard deviation of each component's scores."""
        return np.sqrt(self.explained_variance_m2)

    def reconstruct(self, scores_m: np.ndarray) -> np.ndarray:
        """(..., J', 3) postures, metres, root frame, of scores (..., M') on the first M' components."""
        scores_m = np.asarray(scores_m, dtype=np.float64)
        m = scores_m.shape[-1]
        flat = self.mean_m.reshape(-1) + scores_m @ self.components[:m].reshape(m, -1)
        return flat.reshape(scores_m.shape[:-1] + self.mean_m.shape)

    def n_components_for(self, fraction: float) -> int:
        """Fewest components whose explained variance ratios add up to at least ``fraction``."""
        cumulative = np.cumsum(self.explained_variance_ratio)
        return int(min(np.searchsorted(cumulative, fraction - 1e-12) + 1, len(cumulative)))


def fit_pose_pca(
    postures_m: np.ndarray,
    *,
    joint_names: Sequence[str],
    joint_indices: np.ndarray,
    parents: np.ndarray,
    frame_positions: np.ndarray,
) -> PosePCA:
    """PCA of postures (T', J', 3) metres, root frame (from :func:`joints_in_root_frame`).

    ``parents`` are the model's (J,) parents; they are mapped onto ``joint_indices``.

    Raises:
        ValueError: fewer than two frames, or postures that never change.
    """
    postures_m = np.asarray(postures_m, dtype=np.float64)
    t = postures_m.shape[0]
    if t < 2:
        raise ValueError(f"a posture PCA needs at least 2 frames, got {t}")
    flat = postures_m.reshape(t, -1)
    mean = flat.mean(axis=0)
    centred = flat - mean
    # eigh of the (3J' × 3J') covariance: small whatever T is, unlike an SVD of (T × 3J').
    covariance = centred.T @ centred / (t - 1)
    values, vectors = np.linalg.eigh(covariance)
    order = np.argsort(values)[::-1]
    values, vectors = np.clip(values[order], 0.0, None), vectors[:, order]
    total = values.sum()
    if not total > 0:
        raise ValueError("the postures never change: no variance to explain")
    largest = np.argmax(np.abs(vectors), axis=0)
    vectors = vectors * np.sign(vectors[largest, np.arange(vectors.shape[1])])
    index_of = {int(j): i for i, j in enumerate(joint_indices)}
    local_parents = np.array([index_of.get(int(parents[j]), -1) for j in joint_indices], dtype=np.int64)
    return PosePCA(
        joint_names=tuple(joint_names),
        joint_indices=np.asarray(joint_indices, dtype=np.int64),
        parents=local_parents,
        frame_positions=np.asarray(frame_positions, dtype=np.int64),
        mean_m=mean.reshape(postures_m.shape[1:]),
        components=vectors.T.reshape((-1,) + postures_m.shape[1:]),
        explained_variance_m2=values,
        explained_variance_ratio=values / total,
        scores_m=centred @ vectors,
    )
