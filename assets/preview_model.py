#!/usr/bin/env python3
"""Render preview pictures of assets/mouse.glb at rest and in a few poses (maintainers' check).

Reads the glb with pygltflib, poses it with a small numpy implementation of armo's skinning
formula (docs: ARCHITECTURE.md, "The body model"):

    G_j  = Π_{i ∈ A(j)} [ exp(θ_i) exp(θ*_i) | α_i J*_i ]
    M'_i = Σ_j W_ij G_j (G*_j)^{-1} [M*_i; 1]

and writes flat-shaded orthographic matplotlib pictures (side, top, front; painter's algorithm
with back-face culling, equal aspect) to /tmp/armo-preview/.
Usage: python assets/preview_model.py [model.glb] [out_dir]
"""
from __future__ import annotations

import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pygltflib  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent


class Model:
    def __init__(self, path):
        gl = pygltflib.GLTF2().load_binary(str(path))
        blob = gl.binary_blob()

        def read(acc_idx, dtype, width):
            acc = gl.accessors[acc_idx]
            view = gl.bufferViews[acc.bufferView]
            a = np.frombuffer(blob, dtype=dtype, count=acc.count * width,
                              offset=view.byteOffset + (acc.byteOffset or 0))
            return a.reshape(acc.count, width)

        skin = gl.skins[0]
        prim = gl.meshes[0].primitives[0]
        self.verts_m = read(prim.attributes.POSITION, np.float32, 3).astype(np.float64)
        self.faces = read(prim.indices, np.uint32, 1).reshape(-1, 3).astype(np.int64)
        self.joints_idx = read(prim.attributes.JOINTS_0, np.uint16, 4).astype(np.int64)
        self.weights = read(prim.attributes.WEIGHTS_0, np.float32, 4).astype(np.float64)
        ibm = read(skin.inverseBindMatrices, np.float32, 16).astype(np.float64)
        self.ibm = np.stack([m.reshape(4, 4).T for m in ibm])  # glTF is column-major
        node_to_joint = {n: j for j, n in enumerate(skin.joints)}
        self.names = [gl.nodes[n].name for n in skin.joints]
        self.parents = [-1] * len(skin.joints)
        for n in skin.joints:
            for c in gl.nodes[n].children or []:
                if c in node_to_joint:
                    self.parents[node_to_joint[c]] = node_to_joint[n]
        self.rest_rot = np.stack([Rotation.from_quat(gl.nodes[n].rotation).as_matrix()
                                  for n in skin.joints])
        self.offsets_m = np.array([gl.nodes[n].translation for n in skin.joints], float)
        self.meta = skin.extras["armo"]
        # the builder writes parents before children; check it (the formula needs that order)
        assert all(p < j for j, p in enumerate(self.parents))

    def index(self, name):
        return self.names.index(name)

    def clip_to_bounds(self, thetas):
        out = thetas.copy()
        for j, n in enumerate(self.names):
            mask = np.array(self.meta["dof_masks"][n], bool)
            b = self.meta["rotvec_bounds"][n]
            out[j] = np.where(mask, np.clip(out[j], b["min"], b["max"]), 0.0)
        return out

    def world_transforms(self, thetas):
        G = np.zeros((len(self.names), 4, 4))
        for j, p in enumerate(self.parents):
            L = np.eye(4)
            L[:3, :3] = Rotation.from_rotvec(thetas[j]).as_matrix() @ self.rest_rot[j]
            L[:3, 3] = self.offsets_m[j]
            G[j] = L if p < 0 else G[p] @ L
        return G

    def pose(self, thetas):
        G = self.world_transforms(thetas)
        A = G @ self.ibm
        vh = np.concatenate([self.verts_m, np.ones((len(self.verts_m), 1))], axis=1)
        out = np.zeros_like(self.verts_m)
        for k in range(4):
            out += self.weights[:, k:k + 1] * np.einsum("nij,nj->ni", A[self.joints_idx[:, k]], vh)[:, :3]
        return out, G[:, :3, 3]


def pose_library(model):
    """name -> θ (J×3, radians, parent-frame components: 0 twist, 1 pitch, 2 yaw)."""
    J = len(model.names)

    def theta(**kw):
        t = np.zeros((J, 3))
        for key, val in kw.items():
            t[model.index(key)] = val
        return model.clip_to_bounds(t)

    tail = {f"tail_{k}": (0, 0, 0) for k in range(9)}
    stride = theta(
        spine_lumbar=(0, 0, 0.15), spine_thoracic=(0, 0, -0.15), neck=(0, -0.2, 0),
        shoulder_l=(0, -0.7, 0), elbow_l=(0, -0.5, 0), wrist_l=(0, 0.5, 0),
        shoulder_r=(0, 0.6, 0), elbow_r=(0, 0.5, 0), wrist_r=(0, -0.6, 0),
        hip_l=(0, 0.7, 0), knee_l=(0, -0.8, 0), ankle_l=(0, 0.5, 0),
        hip_r=(0, -0.7, 0), knee_r=(0, 0.5, 0), ankle_r=(0, -0.6, 0),
        **{f"tail_{k}": (0, -0.05, 0.08 * (1 if k % 2 == 0 else -1)) for k in range(9)})
    turned = theta(
        spine_thoracic=(0, 0, 0.25), neck=(0.2, 0, 0.6), head=(0, 0.2, 0.6),
        **{**{k: (0, 0, -0.2) for k in tail}, "tail_0": (0, -0.3, -0.4)})
    rearing = theta(
        pelvis=(0, -0.9, 0), spine_lumbar=(0, -0.3, 0), spine_thoracic=(0, -0.2, 0),
        neck=(0, 0.5, 0), head=(0, 0.6, 0),
        hip_l=(0, 0.9, 0), hip_r=(0, 0.9, 0), knee_l=(0, -0.3, 0), knee_r=(0, -0.3, 0),
        ankle_l=(0, 0.3, 0), ankle_r=(0, 0.3, 0),
        shoulder_l=(0, -1.2, 0), shoulder_r=(0, -1.2, 0), elbow_l=(0, -1.3, 0),
        elbow_r=(0, -1.3, 0), wrist_l=(0, -0.8, 0), wrist_r=(0, -0.8, 0),
        tail_0=(0, 0.8, 0), tail_1=(0, 0.2, 0), tail_2=(0, 0.1, 0))
    return {"rest": np.zeros((J, 3)), "stride": stride, "head_turned": turned, "rearing": rearing}


# view name -> (screen-x axis, screen-y axis, towards-the-viewer axis), model frame
VIEWS = {
    "side": ((1, 0, 0), (0, 0, 1), (0, -1, 0)),   # the animal's right side (right-handed basis)
    "top": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),     # from above
    "front": ((0, 1, 0), (0, 0, 1), (1, 0, 0)),   # facing the nose
}
FIGSIZE = {"side": (14, 5), "top": (14, 5), "front": (6, 5)}


def draw(ax, verts, faces, keypoints, view):
    """Orthographic, flat-shaded painter's rendering with back-face culling (equal aspect)."""
    basis = np.array(VIEWS[view], float)  # rows: screen x, screen y, towards viewer
    p = verts @ basis.T * 1000.0  # mm
    tri = p[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-30
    front = n[:, 2] > 0
    order = np.argsort(tri[front, :, 2].mean(axis=1))
    tri_f, n_f = tri[front][order], n[front][order]
    light = np.array([-0.35, 0.55, 0.76])
    shade = 0.25 + 0.75 * np.clip(n_f @ (light / np.linalg.norm(light)), 0, 1)
    colours = np.clip(np.array([0.62, 0.58, 0.55])[None] * shade[:, None] * 1.25, 0, 1)
    ax.add_collection(PolyCollection(tri_f[:, :, :2], facecolors=colours,
                                     edgecolors=(0, 0, 0, 0.12), linewidths=0.25))
    if keypoints is not None:
        k = keypoints @ basis.T * 1000.0
        ax.scatter(k[:, 0], k[:, 1], c="red", s=8, zorder=3)
    lo, hi = p.min(0) - 2, p.max(0) + 2
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("mm")


def render(model, name, thetas, out_dir):
    verts, joints = model.pose(thetas)
    kps = np.array([verts[k["vertices"]].mean(axis=0) for k in model.meta["keypoints"]])
    paths = []
    for view in VIEWS:
        fig, ax = plt.subplots(figsize=FIGSIZE[view])
        draw(ax, verts, model.faces, kps, view)
        ax.set_title(f"{name}: {view} (red: keypoints)")
        path = out_dir / f"mouse_{name}_{view}.png"
        fig.savefig(path, dpi=100, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths


def main():
    model_path = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "mouse.glb"
    out_dir = pathlib.Path(sys.argv[2]) if len(sys.argv) > 2 else pathlib.Path("/tmp/armo-preview")
    out_dir.mkdir(parents=True, exist_ok=True)
    model = Model(model_path)
    for name, thetas in pose_library(model).items():
        print(render(model, name, thetas, out_dir))


if __name__ == "__main__":
    main()
