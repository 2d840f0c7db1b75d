"""Reading and writing glTF JSON by hand (json + base64 + NumPy), independent of armo's reader."""

from __future__ import annotations

import base64
import copy
import json
from pathlib import Path

import numpy as np

__all__ = ["GltfFile", "quaternion_matrix", "trs_matrix"]

_COMPONENT_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


class GltfFile:
    """A .gltf whose buffers are base64 data URIs, held as JSON plus decoded buffers."""

    def __init__(self, path: Path) -> None:
        self.json = json.loads(Path(path).read_text())
        self.buffers = [bytearray(base64.b64decode(b["uri"].split(",", 1)[1])) for b in self.json["buffers"]]

    def copy(self) -> "GltfFile":
        other = object.__new__(GltfFile)
        other.json = copy.deepcopy(self.json)
        other.buffers = [bytearray(b) for b in self.buffers]
        return other

    def _layout(self, index: int):
        a = self.json["accessors"][index]
        view = self.json["bufferViews"][a["bufferView"]]
        dtype = np.dtype(_COMPONENT_DTYPES[a["componentType"]])
        n = _TYPE_SIZES[a["type"]]
        stride = view.get("byteStride", n * dtype.itemsize)
        offset = view.get("byteOffset", 0) + a.get("byteOffset", 0)
        return a, view["buffer"], dtype, n, stride, offset

    def accessor(self, index: int) -> np.ndarray:
        """(count, components) array of accessor ``index``, in its stored type."""
        a, buffer, dtype, n, stride, offset = self._layout(index)
        data = self.buffers[buffer]
        return np.stack([np.frombuffer(data, dtype, n, offset + k * stride) for k in range(a["count"])])

    def set_accessor(self, index: int, values: np.ndarray) -> None:
        """Overwrites accessor ``index`` in place (same count and type)."""
        a, buffer, dtype, n, stride, offset = self._layout(index)
        values = np.asarray(values, dtype=dtype).reshape(a["count"], n)
        for k in range(a["count"]):
            start = offset + k * stride
            self.buffers[buffer][start : start + n * dtype.itemsize] = values[k].tobytes()

    def attribute(self, name: str) -> int:
        return self.json["meshes"][0]["primitives"][0]["attributes"][name]

    def write(self, path: Path) -> Path:
        doc = copy.deepcopy(self.json)
        for b, data in zip(doc["buffers"], self.buffers):
            b["uri"] = "data:application/octet-stream;base64," + base64.b64encode(bytes(data)).decode()
            b["byteLength"] = len(data)
        Path(path).write_text(json.dumps(doc))
        return Path(path)

    # --------------------------------------------------------------- scene graph
    def node_name(self, index: int) -> str:
        return self.json["nodes"][index].get("name", f"node_{index}")

    def parent_of(self, index: int):
        for i, node in enumerate(self.json["nodes"]):
            if index in node.get("children", []):
                return i
        return None

    def global_transform(self, index: int, rotations: dict[int, np.ndarray] | None = None) -> np.ndarray:
        """4×4 world transform of node ``index``; ``rotations`` overrides node quaternions (xyzw)."""
        rotations = rotations or {}
        node = self.json["nodes"][index]
        if "matrix" in node:
            local = np.asarray(node["matrix"], dtype=float).reshape(4, 4).T  # column-major
        else:
            local = trs_matrix(
                node.get("translation", [0, 0, 0]),
                rotations.get(index, node.get("rotation", [0, 0, 0, 1])),
                node.get("scale", [1, 1, 1]),
            )
        parent = self.parent_of(index)
        return local if parent is None else self.global_transform(parent, rotations) @ local


def quaternion_matrix(q_xyzw) -> np.ndarray:
    """3×3 rotation of a (normalised) quaternion x, y, z, w."""
    x, y, z, w = np.asarray(q_xyzw, dtype=float) / np.linalg.norm(q_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def trs_matrix(translation, rotation_xyzw, scale) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix(rotation_xyzw) * np.asarray(scale, dtype=float)[None, :]
    m[:3, 3] = translation
    return m
