"""Synthetic behaviour of a head-fixed mouse on a treadmill: shape, gait, turns, grooming, tail.

A session is a sequence of bouts (running, pausing, grooming) whose one-hot labels, smoothed
over ~0.1 s, blend three pose generators:

- running: a trot, the diagonal limb pairs (left fore + right hind, right fore + left hind)
  half a stride apart. A stride phase φ(t) = 2π ∫ f dt with the stride frequency
  f = f_min + (f_max − f_min) s(t) following a smoothly varying speed s ∈ [0, 1]; each limb joint
  flexes/extends (rotation component 1) as ``a_j sin(φ + limb phase + joint lag)``, with
  amplitudes growing with speed; the spine bobs at twice the stride frequency;
- grooming: forelimbs raised to the face, the head lowered, with 4–6 Hz strokes;
- pausing: the rest posture with small postural noise.

On top: turning (a smoothed lateral bend of the spine, component 2, with the neck countering
so that the fixed head stays nearly in place), tail sway (a travelling wave of yaw down the
tail), postural noise on every free component, and a small root jitter (translation ~1–2 mm,
rotation ~2°). Every component is finally passed through a smooth clip that is the identity on
the inner 80 % of its bounds and saturates strictly inside them; frozen components are 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from armo.body_model import BodyModel
from armo.synth.options import SynthOptions

__all__ = [
    "BEHAVIOURS",
    "Motion",
    "smooth_noise",
    "random_shape",
    "behaviour_sequence",
    "make_motion",
    "soft_clip",
]

BEHAVIOURS = ("run", "pause", "groom")
"""Behaviour labels; ``Motion.behaviour`` holds indices into this tuple."""


@dataclass(frozen=True)
class Motion:
    """The pose of every frame, before the placement on the treadmill.

    Attributes:
        rotvecs: (T, J, 3) float64, radians, within the model's bounds, frozen components 0.
        root_offsets_m: (T, 3) float64, metres: the root's jitter about its placed position.
        behaviour: (T,) int64, index into :data:`BEHAVIOURS` of the bout each frame belongs to.
        stride_frequency_hz: (T,) float64, the stride frequency of the gait generator.
        speed: (T,) float64 in [0, 1], the normalised running speed (meaningful while running).
    """

    rotvecs: np.ndarray
    root_offsets_m: np.ndarray
    behaviour: np.ndarray
    stride_frequency_hz: np.ndarray
    speed: np.ndarray


def smooth_noise(rng: np.random.Generator, n_frames: int, sigma_frames: float, size: tuple[int, ...] = ()) -> np.ndarray:
    """Gaussian-smoothed white noise with unit standard deviation, (n_frames, *size)."""
    sigma = max(float(sigma_frames), 1e-6)
    half = int(math.ceil(3.0 * sigma))
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    kernel /= math.sqrt(float(np.sum(kernel**2)))
    white = rng.standard_normal((n_frames + 2 * half, int(np.prod(size, dtype=np.int64))))
    out = np.empty((n_frames, white.shape[1]))
    for c in range(white.shape[1]):
        out[:, c] = np.convolve(white[:, c], kernel, mode="valid")
    return out.reshape((n_frames, *size))


def soft_clip(values: np.ndarray, lower: np.ndarray, upper: np.ndarray, *, linear: float = 0.8, limit: float = 0.97) -> np.ndarray:
    """Identity on the inner ``linear`` part of [lower, upper], then a tanh saturation to
    ``limit`` of the half-range: smooth (C¹) and strictly inside the bounds. Where
    ``lower == upper`` the result is that value."""
    mid = 0.5 * (lower + upper)
    half = 0.5 * (upper - lower)
    d = values - mid
    k = linear * half
    m = limit * half
    excess = np.abs(d) - k
    span = np.where(m - k > 0, m - k, 1.0)
    squashed = np.where(excess > 0, k + (m - k) * np.tanh(np.maximum(excess, 0.0) / span), np.abs(d))
    return np.where(half > 0, mid + np.sign(d) * squashed, lower)


def random_shape(rng: np.random.Generator, model: BodyModel, options: SynthOptions) -> tuple[np.ndarray, float]:
    """Bone scales (J,), one uniform draw per group, clipped into the bounds (fixed joints 1),
    and the overall scale σ."""
    lower, upper = model.bone_scale_bounds
    groups = model.bone_group_index
    bone_scales = np.ones(model.n_joints)
    n_groups = int(groups.max()) + 1 if groups.size else 0
    draws = 1.0 + rng.uniform(-1.0, 1.0, n_groups) * options.bone_scale_spread
    for g in range(n_groups):
        members = groups == g
        lo, hi = float(np.max(lower[members])), float(np.min(upper[members]))
        bone_scales[members] = np.clip(draws[g], lo, hi)
    scale = float(rng.uniform(*options.scale_range))
    return bone_scales, scale


def behaviour_sequence(rng: np.random.Generator, n_frames: int, options: SynthOptions) -> tuple[np.ndarray, np.ndarray]:
    """Bout labels (T,) int64 and their smoothed one-hot blend weights (T, 3), rows summing to 1."""
    weights = np.asarray(options.behaviour_weights, float)
    weights = weights / weights.sum()
    labels = np.empty(n_frames, dtype=np.int64)
    t, previous = 0, -1
    while t < n_frames:
        p = weights.copy()
        if previous >= 0 and p.sum() - p[previous] > 0:
            p[previous] = 0.0  # a new bout is a different behaviour
        p /= p.sum()
        state = int(rng.choice(len(BEHAVIOURS), p=p))
        duration = max(1, int(round(rng.uniform(*options.bout_duration_range_s) * options.fps)))
        labels[t:t + duration] = state
        t += duration
        previous = state
    one_hot = np.eye(len(BEHAVIOURS))[labels]
    sigma = 0.1 * options.fps
    half = int(math.ceil(3 * sigma))
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    kernel /= kernel.sum()
    padded = np.pad(one_hot, ((half, half), (0, 0)), mode="edge")
    blend = np.stack([np.convolve(padded[:, c], kernel, mode="valid") for c in range(len(BEHAVIOURS))], axis=1)
    blend /= blend.sum(axis=1, keepdims=True)
    return labels, blend


# Trot: limb phase offsets (radians); diagonal pairs in phase.
_LIMB_PHASE = {"fore_l": 0.0, "hind_r": 0.0, "fore_r": math.pi, "hind_l": math.pi}

# Running: (joint suffix, limb, flexion amplitude rad, phase lag rad, offset rad).
_GAIT = [
    ("shoulder", "fore", 0.40, 0.0, 0.0),
    ("elbow", "fore", 0.30, -1.2, -0.1),
    ("wrist", "fore", 0.20, -2.0, 0.15),
    ("hip", "hind", 0.45, 0.0, 0.0),
    ("knee", "hind", 0.40, -1.3, 0.0),
    ("ankle", "hind", 0.35, -1.6, 0.0),
    ("foot", "hind", 0.25, -2.3, 0.0),
]

# Grooming posture: (joint, component, rad); "_*" means both sides.
_GROOM_POSTURE = [
    ("shoulder_*", 1, 0.9), ("elbow_*", 1, -1.2), ("wrist_*", 1, 0.45), ("scapula_*", 1, 0.2),
    ("neck", 1, 0.12), ("head", 1, 0.3), ("spine_thoracic", 1, -0.1), ("hip_*", 1, -0.15), ("knee_*", 1, 0.15),
]


def _set(rotvecs: np.ndarray, model: BodyModel, name: str, component: int, values: np.ndarray) -> None:
    names = [name[:-2] + "_l", name[:-2] + "_r"] if name.endswith("_*") else [name]
    for n in names:
        if n in model.joint_names:
            rotvecs[:, model.joint_index(n), component] += values


def make_motion(rng: np.random.Generator, model: BodyModel, n_frames: int, options: SynthOptions) -> Motion:
    """Rotations (T, J, 3) and root jitter (T, 3) of a whole session; see the module docs."""
    fps = options.fps
    t_s = np.arange(n_frames) / fps
    labels, blend = behaviour_sequence(rng, n_frames, options)
    w_run, w_pause, w_groom = blend[:, 0], blend[:, 1], blend[:, 2]

    # speed and stride frequency (smooth), stride phase
    speed = 1.0 / (1.0 + np.exp(-1.5 * smooth_noise(rng, n_frames, 0.6 * fps)))
    f_lo, f_hi = options.stride_frequency_range_hz
    margin = 0.1 * (f_hi - f_lo)
    stride_hz = (f_lo + margin) + (f_hi - f_lo - 2 * margin) * speed
    phase = 2 * math.pi * np.cumsum(stride_hz) / fps + rng.uniform(0, 2 * math.pi)
    gait_amplitude = w_run * (0.6 + 0.4 * speed)

    rotvecs = np.zeros((n_frames, model.n_joints, 3))
    for joint, limb, amplitude, lag, offset in _GAIT:
        for side in ("l", "r"):
            limb_phase = _LIMB_PHASE[f"{limb}_{side}"]
            jitter = 1.0 + 0.15 * smooth_noise(rng, n_frames, 0.5 * fps)
            values = gait_amplitude * (amplitude * jitter * np.sin(phase + limb_phase + lag) + offset)
            _set(rotvecs, model, f"{joint}_{side}", 1, values)
    bob = gait_amplitude * 0.05 * np.sin(2 * phase)
    _set(rotvecs, model, "spine_lumbar", 1, bob)
    _set(rotvecs, model, "spine_thoracic", 1, -0.5 * bob)
    _set(rotvecs, model, "neck", 1, -0.5 * bob)

    # grooming: posture plus strokes of the forelimbs
    groom_hz = rng.uniform(4.0, 6.0)
    strokes = np.sin(2 * math.pi * groom_hz * t_s + rng.uniform(0, 2 * math.pi))
    for name, component, value in _GROOM_POSTURE:
        _set(rotvecs, model, name, component, w_groom * value)
    _set(rotvecs, model, "elbow_*", 1, w_groom * 0.25 * strokes)
    _set(rotvecs, model, "shoulder_*", 1, w_groom * 0.12 * strokes)
    _set(rotvecs, model, "head", 1, w_groom * 0.05 * strokes)

    # turning: lateral bend, the neck countering so the (fixed) head stays nearly in place
    turn = options.turn_amplitude_rad * smooth_noise(rng, n_frames, 0.6 * fps) * (w_run + 0.5 * w_pause + 0.2 * w_groom)
    _set(rotvecs, model, "spine_lumbar", 2, 0.6 * turn)
    _set(rotvecs, model, "spine_thoracic", 2, -0.2 * turn)
    _set(rotvecs, model, "neck", 2, -0.3 * turn)
    _set(rotvecs, model, "head", 2, 0.2 * turn)

    # tail: a travelling wave of yaw, amplitude varying, plus slow pitch
    tail = [n for n in model.joint_names if n.startswith("tail_")]
    if tail:
        tail_hz = rng.uniform(0.8, 2.0)
        sway = (options.tail_sway_rad / len(tail)) * (1.0 + 0.4 * smooth_noise(rng, n_frames, 1.0 * fps))
        pitch = 0.08 * smooth_noise(rng, n_frames, 0.8 * fps)
        tail_phase = 2 * math.pi * tail_hz * t_s + rng.uniform(0, 2 * math.pi)
        for k, name in enumerate(tail):
            _set(rotvecs, model, name, 2, 2.0 * sway * np.sin(tail_phase - 0.5 * k) - 0.5 * turn / len(tail))
            _set(rotvecs, model, name, 1, pitch * (1.0 if k < 3 else 0.5))

    # postural noise on every free component, root jitter
    rotvecs += options.posture_noise_rad * smooth_noise(rng, n_frames, 0.3 * fps, (model.n_joints, 3))
    root = int(np.flatnonzero(model.parents < 0)[0])
    rotvecs[:, root] = options.root_jitter_rad * smooth_noise(rng, n_frames, 0.4 * fps, (3,))
    rotvecs[:, root, 2] += -0.15 * turn
    root_offsets = options.root_jitter_m * smooth_noise(rng, n_frames, 0.3 * fps, (3,))

    lower, upper = model.rotvec_bounds
    rotvecs = soft_clip(rotvecs, lower, upper) * model.dof_masks
    return Motion(rotvecs, root_offsets, labels, stride_hz, speed)
