"""An independent NumPy implementation of the body model (ARCHITECTURE.md, "The body model").

It shares no code with the Rust core: explicit 4×4 homogeneous matrices, its own Rodrigues
formula, and only the model's public description (``parents``, ``rest_rotvecs``,
``rest_offsets``, ``rest_vertices``, ``skin_weights``, ``keypoints``, ``dof_masks``,
``bone_group_index``)::

    G_j  = Π_{i ∈ A(j)} [ exp(θ̃_i) exp(θ*_i) | α̃_i J*_i ; 0 0 0 1 ]
    G*_j = Π_{i ∈ A(j)} [ exp(θ*_i)          | J*_i     ; 0 0 0 1 ]
    M_i  = σ Σ_j W_ij G_j (G*_j)^{-1} [M*_i; 1] + γ        J_j = σ G_j[:3, 3] + γ
    P_k  = mean of M_i over V_k (or J_j for a joint keypoint)

θ̃ is θ with the frozen components (``dof_masks`` False) set to 0, α̃ is α for a joint in a
bone-scale group and 1 for one in none.

Every function accepts complex parameters, so that derivatives can be taken by the complex
step ``∂f/∂x ≈ Im f(x + i h) / h`` (h = 1e-30: exact to rounding, no cancellation). For that
the Rodrigues coefficients are written as analytic functions of t² = θ·θ (not of |θ|).
"""

from __future__ import annotations

import numpy as np

__all__ = ["rodrigues", "joint_transforms", "pose_reference", "rest_joint_transforms"]


def _rodrigues_coefficients(t2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a = sin t / t and b = (1 − cos t) / t² as analytic functions of t² (real or complex)."""
    t2 = np.asarray(t2)
    small = np.abs(t2) < 1e-4
    # Series: exact to rounding for |t²| < 1e-4 (next term t¹⁰/11! ~ 1e-28).
    a_series = 1 - t2 / 6 * (1 - t2 / 20 * (1 - t2 / 42 * (1 - t2 / 72)))
    b_series = 0.5 * (1 - t2 / 12 * (1 - t2 / 30 * (1 - t2 / 56 * (1 - t2 / 90))))
    t = np.sqrt(np.where(small, 1.0, t2))
    a_closed = np.sin(t) / t
    half = np.sin(t / 2) / t
    b_closed = 2 * half * half  # (1 − cos t)/t² without the cancellation of 1 − cos t
    return np.where(small, a_series, a_closed), np.where(small, b_series, b_closed)


def rodrigues(rotvecs: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle vectors (radians) → (..., 3, 3) rotation matrices."""
    rotvecs = np.asarray(rotvecs)
    x, y, z = rotvecs[..., 0], rotvecs[..., 1], rotvecs[..., 2]
    zero = np.zeros_like(x)
    k = np.stack(
        [np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2
    )
    a, b = _rodrigues_coefficients(x * x + y * y + z * z)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def _homogeneous(rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """(J, 3, 3), (J, 3) → (J, 4, 4)."""
    j = rotations.shape[0]
    dtype = np.result_type(rotations, translations)
    out = np.zeros((j, 4, 4), dtype=dtype)
    out[:, :3, :3] = rotations
    out[:, :3, 3] = translations
    out[:, 3, 3] = 1.0
    return out


def _chain(parents: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Composes (J, 4, 4) local transforms down the tree: G_j = G_parent L_j."""
    world = np.empty_like(local)
    for j, p in enumerate(parents):
        world[j] = local[j] if p < 0 else world[p] @ local[j]
    return world


def rest_joint_transforms(model) -> np.ndarray:
    """G*_j, (J, 4, 4): the rest (bind) transforms of the joints, model frame."""
    local = _homogeneous(rodrigues(model.rest_rotvecs), model.rest_offsets)
    return _chain(model.parents, local)


def joint_transforms(model, bone_scales: np.ndarray, rotvecs: np.ndarray) -> np.ndarray:
    """G_j for one frame, (J, 4, 4); ``bone_scales`` (J,), ``rotvecs`` (J, 3)."""
    masked = rotvecs * model.dof_masks
    scales = np.where(model.bone_group_index >= 0, bone_scales, 1.0)
    rotations = rodrigues(masked) @ rodrigues(model.rest_rotvecs)
    local = _homogeneous(rotations, scales[:, None] * model.rest_offsets)
    return _chain(model.parents, local)


def pose_reference(model, bone_scales, rotvecs, translations, scale):
    """Poses every frame.

    Args:
        bone_scales: (J,) α.  rotvecs: (T, J, 3) θ, radians.  translations: (T, 3) γ, metres.
        scale: σ.  Any of them may be complex (complex-step derivatives).

    Returns:
        vertices (T, N, 3), joints (T, J, 3), keypoints (T, K, 3): metres, world frame.
    """
    rest_inverse = np.linalg.inv(rest_joint_transforms(model))
    rest_h = np.concatenate([model.rest_vertices, np.ones((model.n_vertices, 1))], axis=1)
    joint_index = {name: i for i, name in enumerate(model.joint_names)}
    out_v, out_j, out_k = [], [], []
    for t in range(np.shape(rotvecs)[0]):
        world = joint_transforms(model, bone_scales, rotvecs[t])
        skinning = world @ rest_inverse  # (J, 4, 4): G_j (G*_j)^{-1}
        blended = np.einsum("nj,jab->nab", model.skin_weights, skinning)  # (N, 4, 4)
        posed = np.einsum("nab,nb->na", blended, rest_h)[:, :3]
        vertices = scale * posed + translations[t]
        joints = scale * world[:, :3, 3] + translations[t]
        keypoints = []
        for k in model.keypoints:
            if k.vertices is not None:
                keypoints.append(vertices[list(k.vertices)].mean(axis=0))
            else:
                keypoints.append(joints[joint_index[k.joint]])
        out_v.append(vertices)
        out_j.append(joints)
        out_k.append(np.stack(keypoints) if keypoints else np.zeros((0, 3), dtype=vertices.dtype))
    return np.stack(out_v), np.stack(out_j), np.stack(out_k)
