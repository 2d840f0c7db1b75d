"""The fitted mesh as an animated glTF 2.0 binary file (:func:`to_gltf_animation`).

armo poses the mesh by (see docs/model-format.md)::

    G_j = Π_{i ∈ A(j)} [ exp(θ_i) exp(θ*_i) | α_i J*_i ]
    M   = σ Σ_j W_ij G_j (G*_j)^{-1} M* + γ

which is glTF skinning (``Σ_j w_ij · global(joint_j) · IBM_j · v_i``) of the model's own glb
(``BodyModel.save``: one node per joint with ``IBM_j = (G*_j)^{-1}``) when

- joint node j has the static translation ``α_j J*_j`` and the animated rotation
  ``quat(exp(θ_j) exp(θ*_j))``;
- a node ``armo_root`` above the root joint has the static scale ``σ`` and the animated
  translation ``γ``.

The animation ``armo_fit`` samples every exported frame at ``frame / fps`` seconds of the
recording (LINEAR interpolation). The file is written without loading all frames: its layout
is computed first and the frames are streamed into the binary chunk.
"""

from __future__ import annotations

import json
import os
import struct
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional

import numpy as np

from armo.exports._common import (
    CHUNK_FRAMES,
    ExportError,
    PathLike,
    atomic_path,
    check_increasing,
    chunks,
    frame_positions,
    resolve_fps,
)

if TYPE_CHECKING:
    from armo.body_model import BodyModel
    from armo.results.results import Frames, Results

__all__ = ["to_gltf_animation", "joint_quaternions", "quaternion_from_rotvec", "ROOT_NODE_NAME", "ANIMATION_NAME"]

ROOT_NODE_NAME = "armo_root"
ANIMATION_NAME = "armo_fit"

_GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_FLOAT = 5126


# ------------------------------------------------------------------------- rotations
def quaternion_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle, radians → (..., 4) unit quaternions ``x, y, z, w`` (glTF's order)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a, with its series near 0
    small = angle < 1e-6
    safe = np.where(small, 1.0, angle)
    factor = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([rotvec * factor, np.cos(half)], axis=-1)


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of ``x, y, z, w`` quaternions (the rotation ``R(a) R(b)``)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def joint_quaternions(rotvecs: np.ndarray, rest_rotvecs: np.ndarray) -> np.ndarray:
    """(T, J, 3) θ and (J, 3) θ* → (T, J, 4) the local rotations ``quat(exp(θ_j) exp(θ*_j))``
    of the joint nodes, ``x, y, z, w``, unit length."""
    q = quaternion_multiply(quaternion_from_rotvec(rotvecs), quaternion_from_rotvec(rest_rotvecs)[None])
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _continuous(q: np.ndarray, previous: Optional[np.ndarray]) -> np.ndarray:
    """Flips the signs of (T, J, 4) ``q`` so that each follows the one before (``previous``:
    (J, 4), the last of the chunk before; None: the first has w >= 0), so that LINEAR (slerp)
    interpolation between keyframes takes the short way."""
    if previous is None:
        first = np.where(q[0, :, 3] < 0, -1.0, 1.0)
    else:
        first = np.where(np.sum(q[0] * previous, axis=-1) < 0, -1.0, 1.0)
    steps = np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0, -1.0, 1.0)
    signs = np.cumprod(np.concatenate([first[None], steps], axis=0), axis=0)
    return q * signs[..., None]


# ------------------------------------------------------------------------- GLB files
def read_glb(data: bytes) -> tuple[dict[str, Any], bytes]:
    """A GLB file's JSON and binary chunk."""
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC or version != 2:
        raise ExportError("the model's glTF writer did not produce a GLB 2.0 file")
    offset, document, binary = 12, None, b""
    while offset < min(length, len(data)):
        chunk_length, chunk_type = struct.unpack_from("<II", data, offset)
        body = data[offset + 8 : offset + 8 + chunk_length]
        if chunk_type == _CHUNK_JSON:
            document = json.loads(body.decode("utf-8"))
        elif chunk_type == _CHUNK_BIN:
            binary = bytes(body)
        offset += 8 + chunk_length
    if document is None:
        raise ExportError("the model's GLB file has no JSON chunk")
    return document, binary


def _model_glb(model: "BodyModel") -> tuple[dict[str, Any], bytes]:
    with tempfile.TemporaryDirectory(prefix="armo_gltf_") as folder:
        path = Path(folder) / "model.glb"
        model.save(path)
        return read_glb(path.read_bytes())


def _pad4(n: int) -> int:
    return (n + 3) & ~3


# ------------------------------------------------------------------------- the exporter
def to_gltf_animation(
    results: "Results",
    path: PathLike,
    *,
    frames: "Frames" = None,
    fps: Optional[float] = None,
    chunk_frames: int = CHUNK_FRAMES,
) -> str:
    """Writes the fitted mesh as an animated binary glTF (``.glb``).

    The file holds the model's skinned mesh and skeleton (one node per joint, named after it,
    under a node ``armo_root`` that carries the fitted scale σ and the root translation γ) and
    one animation, ``armo_fit``: a keyframe per exported frame at ``frame / fps`` seconds of the
    recording, with the rotation of every joint and the translation of ``armo_root``. Skinned
    by a glTF viewer (Blender, three.js, ...), keyframe t gives ``results.vertices(t)`` (metres,
    world frame, up to float32 rounding). In Blender, set the scene's frame rate to ``fps``
    before importing so that Blender frame n is recording frame n.

    Args:
        results: the fitted results.
        path: the ``.glb`` file (parent folders are created; an existing file is replaced only
            once the new one is complete).
        frames: positions ``0..T-1`` to animate, in increasing order (default all).
        fps: frames per second, when the results do not hold it.
        chunk_frames: frames read from the results at a time.

    Returns:
        the path written.

    Raises:
        ExportError: no frame rate known, no frames, or frames out of order.
    """
    fps = resolve_fps(results, fps, "an animated glTF", required=True)
    assert fps is not None
    positions = frame_positions(results, frames)
    if len(positions) == 0:
        raise ExportError("exporting an animated glTF needs at least one frame")
    frame_numbers = check_increasing(results, positions, "an animated glTF")
    times = (frame_numbers / fps).astype(np.float32)
    if len(times) > 1 and np.any(np.diff(times) <= 0):
        raise ExportError(
            "the keyframe times frame / fps are not strictly increasing in float32 (a recording this long "
            "needs to be exported in parts)"
        )

    model = results.model
    document, model_bin = _model_glb(model)
    n_frames, n_joints = len(positions), model.n_joints
    names = list(model.joint_names)

    skin = document["skins"][0]
    nodes = document["nodes"]
    joint_nodes = [int(j) for j in skin["joints"]]
    by_name = {nodes[j].get("name"): j for j in joint_nodes}
    missing = [name for name in names if name not in by_name]
    if missing:
        raise ExportError(f"the model's glb lacks joint nodes {missing}")
    node_of_joint = [by_name[name] for name in names]
    root_node = node_of_joint[int(np.flatnonzero(np.asarray(model.parents) < 0)[0])]

    # static transforms: joint translations α_j J*_j, rest rotations until the animation starts
    offsets = np.asarray(results.bone_scales, dtype=np.float64)[:, None] * np.asarray(model.rest_offsets)
    first = joint_quaternions(results.rotvecs(positions[:1]), model.rest_rotvecs)[0]
    first_translation = results.translations(positions[:1])[0]
    for j, node in enumerate(node_of_joint):
        nodes[node].pop("matrix", None)
        nodes[node]["translation"] = [float(v) for v in offsets[j]]
        nodes[node]["rotation"] = [float(v) for v in first[j]]
        nodes[node].pop("scale", None)
    armature = len(nodes)
    scale = float(results.scale)
    nodes.append(
        {
            "name": ROOT_NODE_NAME,
            "translation": [float(v) for v in first_translation],
            "scale": [scale, scale, scale],
            "children": [root_node],
        }
    )
    for node in nodes[:armature]:  # armo's frame is the file's: the root joint hangs under armo_root only
        if root_node in node.get("children", []):
            node["children"] = [c for c in node["children"] if c != root_node]
            if not node["children"]:
                del node["children"]
    scene = document["scenes"][document.get("scene", 0)]
    scene["nodes"] = [armature] + [n for n in scene["nodes"] if n != root_node]
    skin["skeleton"] = armature

    # binary layout after the model's data: times, J rotation tracks, the root translation track
    base = _pad4(len(model_bin))
    views, accessors = document.setdefault("bufferViews", []), document.setdefault("accessors", [])

    def add_track(offset: int, count: int, kind: str, width: int, **extra: Any) -> int:
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": count * width * 4})
        accessors.append({"bufferView": len(views) - 1, "componentType": _FLOAT, "count": count, "type": kind, **extra})
        return len(accessors) - 1

    times_offset = base
    rotations_offset = times_offset + 4 * n_frames
    translations_offset = rotations_offset + 16 * n_frames * n_joints
    total_bin = translations_offset + 12 * n_frames
    time_accessor = add_track(times_offset, n_frames, "SCALAR", 1, min=[float(times[0])], max=[float(times[-1])])
    samplers, channels = [], []
    for j in range(n_joints):
        accessor = add_track(rotations_offset + 16 * n_frames * j, n_frames, "VEC4", 4)
        samplers.append({"input": time_accessor, "output": accessor, "interpolation": "LINEAR"})
        channels.append({"sampler": j, "target": {"node": node_of_joint[j], "path": "rotation"}})
    accessor = add_track(translations_offset, n_frames, "VEC3", 3)
    samplers.append({"input": time_accessor, "output": accessor, "interpolation": "LINEAR"})
    channels.append({"sampler": n_joints, "target": {"node": armature, "path": "translation"}})
    document["animations"] = [
        {
            "name": ANIMATION_NAME,
            "samplers": samplers,
            "channels": channels,
            "extras": {
                "armo": {
                    "fps": fps,
                    "first_frame": int(frame_numbers[0]),
                    "last_frame": int(frame_numbers[-1]),
                    "n_keyframes": int(n_frames),
                    "units": "metres",
                }
            },
        }
    ]
    document["buffers"] = [{"byteLength": total_bin}]
    asset = document.setdefault("asset", {"version": "2.0"})
    asset["generator"] = f"{asset.get('generator', 'armo')} + armo.exports.gltf_animation"

    json_bytes = json.dumps(document, separators=(",", ":")).encode("utf-8")
    json_bytes += b" " * (_pad4(len(json_bytes)) - len(json_bytes))
    bin_offset = 12 + 8 + len(json_bytes) + 8
    total = bin_offset + total_bin

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as out:
            out.write(struct.pack("<III", _GLB_MAGIC, 2, total))
            out.write(struct.pack("<II", len(json_bytes), _CHUNK_JSON))
            out.write(json_bytes)
            out.write(struct.pack("<II", total_bin, _CHUNK_BIN))
            out.write(model_bin + b"\0" * (base - len(model_bin)))
            out.write(times.astype("<f4").tobytes())
            out.truncate(total)
            # rotation tracks are joint after joint: each chunk of frames goes to J places
            previous: Optional[np.ndarray] = None
            start = 0
            for piece in chunks(positions, chunk_frames):
                q = _continuous(joint_quaternions(results.rotvecs(piece), model.rest_rotvecs), previous)
                previous = q[-1]
                for j in range(n_joints):
                    out.seek(bin_offset + rotations_offset + 16 * (n_frames * j + start))
                    out.write(q[:, j].astype("<f4").tobytes())
                out.seek(bin_offset + translations_offset + 12 * start)
                out.write(results.translations(piece).astype("<f4").tobytes())
                start += len(piece)
    return os.fspath(path)
