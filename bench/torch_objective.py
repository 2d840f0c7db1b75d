"""The ArMo objective in PyTorch, written the way the paper did it (the baseline of issue 3 §5).

Autograd through everything: batched Rodrigues, forward kinematics as chains of 4×4 matrices,
linear blend skinning of the full mesh, keypoints as centroids of vertex sets, pinhole
projection with OpenCV's rational distortion (and skew), Geman–McClure on the squared pixel
residual (confidence weighted, missing detections masked), the point-cloud term against the
surface APPROXIMATED by points sampled on it (fixed barycentric coordinates, nearest sample by
``torch.cdist``/argmin), the temporal term (norms of frame differences), the bound penalties and
the L1 pull to the rest pose. The weights are those of ``armo.FitOptions``:

    L = (1/T) Σ_t ( λ_kp L_kp + λ_pc L_pc + λ_θ1 L_θ1 + λ_θ2 L_θ2 ) + λ_time L_time + λ_α L_α

Everything but the point-cloud term is the same function as armo's core objective
(``crates/armo-core/src/objective``); ``bench/torch_baseline.py`` checks that they agree.

Parameters (a :class:`TorchParams`): bone scales per group (G,), rotvecs (T, J, 3), translations
(T, 3), scale σ (scalar). Frozen rotation components are multiplied by 0 (so get no gradient).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

import armo

MIN_DEPTH_M = 1e-6  # as the core: a point this close to the camera plane, or behind it, has no projection


@dataclass
class TorchParams:
    group_bone_scales: torch.Tensor  # (G,)
    rotvecs: torch.Tensor  # (T, J, 3) radians
    translations: torch.Tensor  # (T, 3) metres
    scale: torch.Tensor  # () σ

    def tensors(self) -> list[torch.Tensor]:
        return [self.group_bone_scales, self.rotvecs, self.translations, self.scale]


class TorchBodyModel:
    """The arrays of an ``armo.BodyModel`` as tensors, and posing by autograd-friendly ops."""

    def __init__(self, model: armo.BodyModel, *, dtype: torch.dtype = torch.float64,
                 n_surface_samples: int = 10_000, seed: int = 0) -> None:
        t = lambda a: torch.as_tensor(np.array(a), dtype=dtype)  # noqa: E731
        self.dtype = dtype
        self.parents = [int(p) for p in model.parents]
        self.n_joints = model.n_joints
        self.rest_vertices = t(model.rest_vertices)  # (N, 3)
        self.faces = torch.as_tensor(np.array(model.faces), dtype=torch.long)  # (F, 3)
        self.skin_weights = t(model.skin_weights)  # (N, J), dense as the paper's
        self.dof_masks = t(model.dof_masks.astype(np.float64))  # (J, 3)
        self.rotvec_min, self.rotvec_max = (t(b) for b in model.rotvec_bounds)
        self.bone_scale_min, self.bone_scale_max = (t(b) for b in model.bone_scale_bounds)
        self.group_of_joint = torch.as_tensor(np.array(model.bone_group_index), dtype=torch.long)  # (J,), -1: none
        self.n_groups = int(model.bone_group_index.max()) + 1
        self.first_joint_of_group = torch.as_tensor(
            [int(np.flatnonzero(model.bone_group_index == g)[0]) for g in range(self.n_groups)], dtype=torch.long)
        self.rest_offsets = t(model.rest_offsets)  # (J, 3)
        self.rest_rotations = rodrigues(t(model.rest_rotvecs))  # (J, 3, 3)
        rest = chain_transforms(self.parents, local_transforms(self.rest_rotations, self.rest_offsets))
        self.inverse_rest_transforms = torch.linalg.inv(rest)  # (J, 4, 4): (G*_j)^-1
        self.keypoint_vertex_sets = [torch.as_tensor(k.vertices, dtype=torch.long) for k in model.keypoints]
        if any(k.vertices is None for k in model.keypoints):
            raise ValueError("the torch baseline supports keypoints defined by vertex sets only")
        self.surface_faces, self.surface_barycentric = sample_surface(model, n_surface_samples, seed, dtype)

    def group_scales_of(self, bone_scales: np.ndarray) -> np.ndarray:
        """(G,) the shared value of each group from armo's per-joint bone scales (J,)."""
        return np.asarray(bone_scales)[self.first_joint_of_group.numpy()]

    def joint_bone_scales(self, group_bone_scales: torch.Tensor) -> torch.Tensor:
        """(J,) α̃: the group's scale, 1 for a joint in no group."""
        ones = torch.ones(self.n_joints, dtype=self.dtype)
        grouped = group_bone_scales[self.group_of_joint.clamp(min=0)]
        return torch.where(self.group_of_joint >= 0, grouped, ones)

    def masked(self, rotvecs: torch.Tensor) -> torch.Tensor:
        return rotvecs * self.dof_masks

    def joint_transforms(self, params: TorchParams) -> torch.Tensor:
        """(T, J, 4, 4) G_j, model frame, before σ and γ."""
        rotations = rodrigues(self.masked(params.rotvecs)) @ self.rest_rotations  # (T, J, 3, 3)
        offsets = self.joint_bone_scales(params.group_bone_scales)[:, None] * self.rest_offsets  # (J, 3)
        return chain_transforms(self.parents, local_transforms(rotations, offsets.expand(rotations.shape[0], -1, -1)))

    def skin(self, params: TorchParams) -> torch.Tensor:
        """(T, N, 3) posed vertices, metres, world frame (linear blend skinning of the full mesh)."""
        skinning = self.joint_transforms(params) @ self.inverse_rest_transforms  # (T, J, 4, 4)
        t_frames, n_joints = skinning.shape[:2]
        blended = (self.skin_weights @ skinning[:, :, :3, :].reshape(t_frames, n_joints, 12))  # (T, N, 12)
        blended = blended.reshape(t_frames, -1, 3, 4)
        v = (blended[..., :3] * self.rest_vertices[None, :, None, :]).sum(-1) + blended[..., 3]
        return params.scale * v + params.translations[:, None, :]

    def keypoints(self, vertices: torch.Tensor) -> torch.Tensor:
        """(T, K, 3) keypoints: centroids of their vertex sets."""
        return torch.stack([vertices[:, idx].mean(dim=1) for idx in self.keypoint_vertex_sets], dim=1)

    def surface_samples(self, vertices: torch.Tensor) -> torch.Tensor:
        """(T, S, 3) the sampled surface points of the posed mesh."""
        corners = vertices[:, self.faces[self.surface_faces]]  # (T, S, 3, 3)
        return (corners * self.surface_barycentric[None, :, :, None]).sum(dim=2)


def rodrigues(rotvecs: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) exp of (..., 3) axis-angle vectors; Taylor series near 0 so gradients stay finite."""
    theta2 = (rotvecs**2).sum(-1)
    small = theta2 < 1e-8
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / torch.where(small, torch.ones_like(theta2), theta2))
    x, y, z = rotvecs.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(rotvecs.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=rotvecs.dtype).expand_as(k)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def local_transforms(rotations: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """(..., J, 4, 4) [R | t; 0 0 0 1]."""
    top = torch.cat([rotations, offsets[..., None]], dim=-1)
    bottom = torch.zeros(top.shape[:-2] + (1, 4), dtype=top.dtype)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)


def chain_transforms(parents: Sequence[int], local: torch.Tensor) -> torch.Tensor:
    """(..., J, 4, 4) world transforms: the product of the local ones from the root (parents first)."""
    world: list[torch.Tensor] = []
    for j, p in enumerate(parents):
        world.append(local[..., j, :, :] if p < 0 else world[p] @ local[..., j, :, :])
    return torch.stack(world, dim=-3)


def sample_surface(model: armo.BodyModel, n: int, seed: int, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` points on the rest surface, area weighted: (face index (n,), barycentric (n, 3))."""
    rng = np.random.default_rng(seed)
    v = model.rest_vertices[model.faces]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    faces = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    barycentric = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
    return torch.as_tensor(faces, dtype=torch.long), torch.as_tensor(barycentric, dtype=dtype)


class TorchCameras:
    """OpenCV pinhole cameras (rational distortion k1 k2 p1 p2 k3 k4 k5 k6, skew) as tensors."""

    def __init__(self, cameras: armo.CameraGroup, dtype: torch.dtype = torch.float64) -> None:
        cams = list(cameras)
        t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=dtype)  # noqa: E731
        self.rotations = t([c.rotation_camera_from_world for c in cams])  # (C, 3, 3)
        self.translations = t([c.translation_camera_from_world_m for c in cams])  # (C, 3)
        self.matrices = t([c.matrix for c in cams])  # (C, 3, 3)
        self.distortions = t([c.distortion for c in cams])  # (C, 8)

    def project(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(T, K, 3) world points → pixels (T, C, K, 2) and in-front mask (T, C, K)."""
        p = torch.einsum("cab,tkb->tcka", self.rotations, points) + self.translations[None, :, None, :]
        z = p[..., 2]
        in_front = z > MIN_DEPTH_M
        z_safe = torch.where(in_front, z, torch.ones_like(z))
        x, y = p[..., 0] / z_safe, p[..., 1] / z_safe
        d = self.distortions[None, :, None, :]
        k1, k2, p1, p2, k3, k4, k5, k6 = d.unbind(-1)
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        m = self.matrices[None, :, None]
        u = m[..., 0, 0] * xd + m[..., 0, 1] * yd + m[..., 0, 2]
        v = m[..., 1, 1] * yd + m[..., 1, 2]
        return torch.stack([u, v], dim=-1), in_front


@dataclass(frozen=True)
class TorchObservations:
    """Keypoints (T, C, K, 3) with missing ones zeroed and masked, and clouds (T lists of (P, 3))."""

    pixels: torch.Tensor  # (T, C, K, 2)
    confidence: torch.Tensor  # (T, C, K), 0 where missing
    clouds: list[torch.Tensor]

    @classmethod
    def of(cls, keypoints: np.ndarray, points: Sequence[np.ndarray], dtype: torch.dtype = torch.float64) -> "TorchObservations":
        kp = np.asarray(keypoints, dtype=np.float64)
        observed = np.isfinite(kp).all(axis=-1) & (kp[..., 2] > 0)
        pixels = np.where(observed[..., None], np.nan_to_num(kp[..., :2]), 0.0)
        confidence = np.where(observed, kp[..., 2], 0.0)
        return cls(torch.as_tensor(pixels, dtype=dtype), torch.as_tensor(confidence, dtype=dtype),
                   [torch.as_tensor(np.asarray(p), dtype=dtype).reshape(-1, 3) for p in points])


def geman_mcclure(q: torch.Tensor, scale_px: float) -> torch.Tensor:
    """ρ(q) = s² q / (s² + q) of the squared residual q (px²)."""
    s2 = scale_px * scale_px
    return s2 * q / (s2 + q)


def keypoint_terms(model: TorchBodyModel, cameras: TorchCameras, vertices: torch.Tensor,
                   obs: TorchObservations, scale_px: float) -> torch.Tensor:
    """(T,) L_kp^t, px²."""
    pixels, in_front = cameras.project(model.keypoints(vertices))
    q = ((pixels - obs.pixels) ** 2).sum(-1)
    weight = torch.where(in_front, obs.confidence, torch.zeros_like(obs.confidence))
    return (weight * geman_mcclure(q, scale_px)).sum(dim=(1, 2))


NEAREST_CHUNK_FRAMES = 16  # frames per torch.cdist call (memory: chunk × P × S distances)


def point_cloud_terms(model: TorchBodyModel, vertices: torch.Tensor, obs: TorchObservations) -> torch.Tensor:
    """(T,) L_pc^t ≈ mean over cloud points of the squared distance to the nearest SAMPLED surface
    point, m². The nearest sample is found by ``torch.cdist``/argmin without a graph (chunks of
    frames); the loss is recomputed from those samples with one, which is the gradient of the
    min (it flows only to the argmin) without keeping T × P × S distances for the backward pass."""
    samples = model.surface_samples(vertices)  # (T, S, 3)
    out = []
    for t, cloud in enumerate(obs.clouds):
        if len(cloud) == 0:
            out.append(samples.new_zeros(()))
            continue
        with torch.no_grad():
            nearest = torch.cdist(cloud[None], samples[t : t + 1].detach())[0].argmin(dim=1)
        out.append(((cloud - samples[t, nearest]) ** 2).sum(-1).mean())
    return torch.stack(out)


def point_cloud_terms_padded(model: TorchBodyModel, vertices: torch.Tensor, obs: TorchObservations) -> torch.Tensor:
    """As :func:`point_cloud_terms`, batched: clouds padded to one size, ``NEAREST_CHUNK_FRAMES``
    frames per ``torch.cdist``. Used when every frame has a cloud."""
    samples = model.surface_samples(vertices)
    counts = torch.as_tensor([len(c) for c in obs.clouds])
    p_max = int(counts.max())
    padded = torch.zeros((len(obs.clouds), p_max, 3), dtype=vertices.dtype)
    for t, c in enumerate(obs.clouds):
        padded[t, : len(c)] = c
    valid = (torch.arange(p_max)[None, :] < counts[:, None]).to(vertices.dtype)
    nearest = torch.empty((len(obs.clouds), p_max), dtype=torch.long)
    with torch.no_grad():
        detached = samples.detach()
        for s in range(0, len(obs.clouds), NEAREST_CHUNK_FRAMES):
            e = s + NEAREST_CHUNK_FRAMES
            nearest[s:e] = torch.cdist(padded[s:e], detached[s:e]).argmin(dim=2)
    chosen = torch.gather(samples, 1, nearest[..., None].expand(-1, -1, 3))
    squared = ((padded - chosen) ** 2).sum(-1) * valid
    return squared.sum(1) / counts.clamp(min=1).to(vertices.dtype)


def box_penalty(x: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """max(0, x − hi, lo − x)."""
    return torch.clamp(x - hi, min=0) + torch.clamp(lo - x, min=0)


def objective(model: TorchBodyModel, cameras: TorchCameras, obs: TorchObservations, params: TorchParams,
              options: armo.FitOptions) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L and its unweighted terms: per frame (T,) keypoints, point_cloud, rotvec_bounds, rest_pose;
    temporal (T−1,) per transition; bone_scale_bounds ()."""
    t_frames = params.rotvecs.shape[0]
    vertices = model.skin(params)
    masked = model.masked(params.rotvecs)
    mask = model.dof_masks
    terms = {
        "keypoints": keypoint_terms(model, cameras, vertices, obs, options.geman_mcclure_scale_px)
        if options.keypoint_weight > 0 else vertices.new_zeros(t_frames),
        "point_cloud": (point_cloud_terms_padded if all(len(c) for c in obs.clouds) else point_cloud_terms)(
            model, vertices, obs) if options.point_cloud_weight > 0 else vertices.new_zeros(t_frames),
        "rotvec_bounds": (box_penalty(masked, model.rotvec_min, model.rotvec_max) * mask).sum(dim=(1, 2)),
        "rest_pose": (masked.abs() * mask).sum(dim=(1, 2)),
    }
    d_theta = (masked[1:] - masked[:-1]).flatten(1)
    d_gamma = params.translations[1:] - params.translations[:-1]
    terms["temporal"] = torch.linalg.vector_norm(d_theta, dim=1) + torch.linalg.vector_norm(d_gamma, dim=1)
    terms["bone_scale_bounds"] = box_penalty(params.group_bone_scales, model.bone_scale_min[model.first_joint_of_group],
                                             model.bone_scale_max[model.first_joint_of_group]).sum()
    per_frame = (options.keypoint_weight * terms["keypoints"] + options.point_cloud_weight * terms["point_cloud"]
                 + options.rotvec_bounds_weight * terms["rotvec_bounds"] + options.rest_pose_weight * terms["rest_pose"])
    value = per_frame.mean() + options.bone_scale_bounds_weight * terms["bone_scale_bounds"]
    if t_frames > 1:
        value = value + options.temporal_weight * terms["temporal"].mean()
    return value, terms


def torch_params(model: TorchBodyModel, params: armo.Params, requires_grad: bool = True) -> TorchParams:
    """An ``armo.Params`` as leaf tensors of the model's dtype."""
    t = lambda a: torch.tensor(np.asarray(a, dtype=np.float64), dtype=model.dtype, requires_grad=requires_grad)  # noqa: E731
    return TorchParams(t(model.group_scales_of(params.bone_scales)), t(params.rotvecs), t(params.translations),
                       t(params.scale))
