"""The articulated body model: loading, posing and the gradients of posing.

The equations (docs/ARCHITECTURE.md in the repository) are implemented in the Rust core::

    G_j  = Π_{i ∈ A(j)} [ exp(θ_i) exp(θ*_i) | α_i J*_i ]
    M_i  = σ Σ_j W_ij G_j (G*_j)^{-1} [M*_i; 1] + γ
    P_k  = mean of M_i over the keypoint's vertex set (or a joint position)
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Mapping, NamedTuple, Optional, Sequence, Union

import numpy as np

from armo import _native
from armo.errors import InvalidValueError, ShapeError
from armo.params import Params

__all__ = ["BodyModel", "PosedModel", "KeypointDefinition"]

PathLike = Union[str, "os.PathLike[str]"]


class PosedModel(NamedTuple):
    """The posed model; an output not asked for is ``None``.

    Attributes:
        vertices: (T, N, 3) float64, metres, world frame.
        joints: (T, J, 3) float64, metres, world frame.
        keypoints: (T, K, 3) float64, metres, world frame.
    """

    vertices: Optional[np.ndarray]
    joints: Optional[np.ndarray]
    keypoints: Optional[np.ndarray]


class KeypointDefinition(NamedTuple):
    """What a keypoint is: the centroid of ``vertices`` (rest-mesh indices) or the joint ``joint``,
    displaced by ``offset_m`` (metres, rest pose, model frame, carried rigidly by the bone the
    keypoint sits on: the joint itself, or the joint of largest skinning weight of the vertices).
    Offsets are where the data placed a lab's keypoint (``FitOptions.place_keypoints``)."""

    name: str
    vertices: Optional[tuple[int, ...]]
    joint: Optional[str]
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def entry(self) -> dict[str, object]:
        """The entry of a keypoint file (:meth:`BodyModel.with_keypoints`) for this definition."""
        out: dict[str, object] = {"name": self.name}
        if self.joint is not None:
            out["joint"] = self.joint
        else:
            out["vertices"] = list(self.vertices or ())
        if any(self.offset_m):
            out["offset_m"] = [float(x) for x in self.offset_m]
        return out


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


class BodyModel:
    """A skinned triangle mesh on a kinematic tree, with keypoints and fitting constraints.

    Load one with :meth:`BodyModel.load`; it is immutable. Posing runs in parallel over frames
    in the Rust core (``n_threads=None`` uses every core).
    """

    def __init__(self, native: _native.Model, recipe: Optional[tuple[tuple[object, ...], ...]] = None,
                 keypoints_replaced: bool = False) -> None:
        self._native = native
        self._keypoints_replaced = keypoints_replaced
        # How the model was made (load, from_bytes, with_keypoints), replayed to unpickle it
        # exactly: a glb round trip would round rotations and weights to float32.
        self._recipe = recipe
        d = native.describe()
        self._joint_names: tuple[str, ...] = tuple(d["joint_names"])
        self._parents = _readonly(np.asarray(d["parents"], dtype=np.int64))
        self._rest_vertices = _readonly(d["rest_vertices"])
        self._faces = _readonly(d["faces"])
        self._skin_weights = _readonly(d["skin_weights"])
        self._rest_rotvecs = _readonly(d["rest_rotvecs"])
        self._rest_offsets = _readonly(d["rest_offsets"])
        self._rest_joint_positions = _readonly(d["rest_joint_positions"])
        self._dof_masks = _readonly(np.asarray(d["dof_masks"], dtype=bool).reshape(-1, 3))
        self._rotvec_min = _readonly(d["rotvec_min"])
        self._rotvec_max = _readonly(d["rotvec_max"])
        self._bone_scale_min = _readonly(d["bone_scale_min"])
        self._bone_scale_max = _readonly(d["bone_scale_max"])
        self._bone_group_names: tuple[str, ...] = tuple(d["bone_group_names"])
        self._bone_groups = _readonly(np.asarray(d["bone_groups"], dtype=np.int64))
        self._keypoints = tuple(
            KeypointDefinition(
                name,
                None if vertices is None else tuple(int(v) for v in vertices),
                None if joint is None else self._joint_names[joint],
                tuple(float(x) for x in offset),  # type: ignore[arg-type]
            )
            for (name, vertices, joint), offset in zip(d["keypoints"], d["keypoint_offsets_m"])
        )
        self._keypoint_carriers = tuple(self._joint_names[j] for j in d["keypoint_carriers"])
        self._n_free_params = int(d["n_free_params"])

    # ----------------------------------------------------------------- loading and saving
    @classmethod
    def load(cls, path: Optional[PathLike] = None) -> BodyModel:
        """Loads a glTF 2.0 skinned mesh (``.glb``/``.gltf``); ``None`` loads the default mouse.

        armo's metadata (keypoints, free components, bounds, symmetry groups) is read from the
        skin's ``extras.armo`` or a sidecar ``<file>.armo.json``; see docs/model-format.md.

        Raises:
            ModelNotFoundError: the file does not exist.
            ModelFileError: the file is not a usable glTF skinned mesh.
            InvalidModelError: the model is inconsistent (tree, weights, keypoints, bounds).
        """
        source = None if path is None else os.path.abspath(os.fspath(path))
        return cls(_native.Model.load(source), (("load", source),))

    #: The built-in rigs of the default mouse (:meth:`builtin`).
    BUILTIN_RIGS = ("head_fixed", "freely_moving")

    @classmethod
    def builtin(cls, rig: str = "head_fixed") -> BodyModel:
        """A built-in rig of the default mouse: ``"head_fixed"`` (the default, :meth:`load` with
        no path) or ``"freely_moving"``, the same mesh with wider spine, neck, head and scapula
        rotation bounds for mice that rear and groom (``assets/build_mouse_model.py --rig``).

        On real labels of a freely moving mouse (DANNCE, bench/real_labels.py, LM solver) the
        freely moving rig lowers the 3D error of clean labels (0.93 → 0.81 mm) but not of noisy
        ones; see bench/RESULTS.md.

        Raises:
            InvalidValueError: an unknown rig name (the message lists the known ones).
        """
        return cls(_native.Model.builtin(rig), (("builtin", rig),))

    @classmethod
    def from_bytes(cls, data: bytes, name: str = "<bytes>") -> BodyModel:
        """Loads a model from the bytes of a ``.glb``/``.gltf`` file (``name`` labels errors)."""
        return cls(_native.Model.from_bytes(data, name), (("bytes", bytes(data), name),))

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        # Models travel to worker processes (Dask, multiprocessing) as the steps that made them,
        # so that the copy is bit-identical; a model loaded from a file needs the file there too.
        if self._recipe is None:
            raise TypeError("this BodyModel was not made by BodyModel.load/from_bytes/with_keypoints and cannot be pickled")
        return (_rebuild_model, (self._recipe,))

    def save(self, path: PathLike) -> None:
        """Writes the model, metadata included, as a binary glTF (``.glb``) file."""
        self._native.write_glb(os.fspath(path))

    def with_keypoints(self, keypoints: Union[PathLike, Mapping[str, object], Sequence[Mapping[str, object]]]) -> BodyModel:
        """A copy whose keypoints are replaced, e.g. to map a lab's DeepLabCut or SLEAP set.

        Args:
            keypoints: a JSON file path, a mapping ``{"keypoints": [...]}`` or the list itself;
                each entry ``{"name": str, "vertices": [int, ...]}`` or ``{"name": str, "joint": str}``,
                optionally with ``"offset_m": [x, y, z]`` (see :class:`KeypointDefinition`),
                e.g. a file written by :meth:`write_keypoints`.

        The copy's keypoints count as a lab's set, not the model's own (:attr:`keypoints_replaced`):
        fits place them from the data by default (``FitOptions.place_keypoints``).
        """
        if isinstance(keypoints, (str, os.PathLike)):
            text = Path(keypoints).read_text()
            try:
                spec = json.loads(text)
            except json.JSONDecodeError as error:
                raise InvalidValueError(
                    f"keypoint file {os.fspath(keypoints)} is not valid JSON ({error}); expected "
                    '{"keypoints": [{"name": ..., "vertices": [...]} or {"name": ..., "joint": ...}]}'
                ) from error
        elif isinstance(keypoints, Mapping):
            spec = dict(keypoints)
        else:
            spec = {"keypoints": list(keypoints)}
        try:
            text = json.dumps(spec, allow_nan=False)
        except ValueError as error:
            bad = [e.get("name") for e in spec.get("keypoints", []) if isinstance(e, Mapping)
                   and not np.isfinite(np.asarray(e.get("offset_m", [0.0]), dtype=float)).all()]
            raise InvalidValueError(f"keypoint set: \"offset_m\" of {bad or 'a keypoint'} is not finite ({error})") from error
        recipe = None if self._recipe is None else self._recipe + (("keypoints", text),)
        return BodyModel(self._native.with_keypoints_json(text), recipe, keypoints_replaced=True)

    def with_keypoint_offsets(self, offsets_m: np.ndarray) -> BodyModel:
        """A copy whose keypoints are moved by ``offsets_m`` (K, 3), added to their offsets
        (metres, rest pose, model frame, each carried by its keypoint's bone): how a fit's
        placed keypoints (:attr:`armo.FitResult.keypoint_offsets`) become a model."""
        offsets = np.asarray(offsets_m, dtype=np.float64)
        if offsets.shape != (self.n_keypoints, 3):
            raise ShapeError(f"keypoint offsets have shape {offsets.shape}; expected (K={self.n_keypoints}, 3)")
        entries = [kp._replace(offset_m=tuple(float(a + b) for a, b in zip(kp.offset_m, d))).entry()
                   for kp, d in zip(self._keypoints, offsets)]
        placed = self.with_keypoints(entries)
        placed._keypoints_replaced = self._keypoints_replaced
        return placed

    def keypoint_set(self) -> dict[str, object]:
        """The keypoints as a keypoint set ``{"keypoints": [...]}`` (offsets included), the
        form :meth:`with_keypoints` takes."""
        return {"keypoints": [kp.entry() for kp in self._keypoints]}

    def write_keypoints(self, path: PathLike) -> None:
        """Writes the keypoints as a JSON keypoint file (offsets included), so that a later
        session of the same lab starts from them: ``BodyModel.load().with_keypoints(path)``."""
        Path(path).write_text(json.dumps(self.keypoint_set(), indent=2) + "\n")

    # ----------------------------------------------------------------- description
    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joint names, (J,), root first, parents before children."""
        return self._joint_names

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        """Keypoint names, (K,)."""
        return tuple(k.name for k in self._keypoints)

    @property
    def keypoints(self) -> tuple[KeypointDefinition, ...]:
        """Keypoint definitions, (K,)."""
        return self._keypoints

    @property
    def keypoint_carriers(self) -> tuple[str, ...]:
        """(K,) the joint whose bone carries each keypoint's offset."""
        return self._keypoint_carriers

    @property
    def keypoint_offsets_m(self) -> np.ndarray:
        """(K, 3) the keypoints' offsets from their definitions' sources, metres, rest pose, model frame."""
        return _readonly(np.array([kp.offset_m for kp in self._keypoints], dtype=np.float64).reshape(-1, 3))

    @property
    def keypoints_replaced(self) -> bool:
        """Whether the keypoints are a set given with :meth:`with_keypoints` (a lab's), not
        the ones the model was loaded with."""
        return self._keypoints_replaced

    @property
    def parents(self) -> np.ndarray:
        """(J,) int64: parent index of each joint, -1 for the root."""
        return self._parents

    @property
    def rest_vertices(self) -> np.ndarray:
        """(N, 3) float64, metres, model frame: the rest mesh M*."""
        return self._rest_vertices

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int64: triangles, counter-clockwise seen from outside."""
        return self._faces

    @property
    def skin_weights(self) -> np.ndarray:
        """(N, J) float64: skinning weights W, rows summing to 1 (dense copy of a sparse matrix)."""
        return self._skin_weights

    @property
    def rest_rotvecs(self) -> np.ndarray:
        """(J, 3) float64, radians: rest rotations θ* relative to the parent."""
        return self._rest_rotvecs

    @property
    def rest_offsets(self) -> np.ndarray:
        """(J, 3) float64, metres: rest offsets J* in the parent's frame."""
        return self._rest_offsets

    @property
    def rest_joint_positions(self) -> np.ndarray:
        """(J, 3) float64, metres, model frame: joint positions at rest."""
        return self._rest_joint_positions

    @property
    def dof_masks(self) -> np.ndarray:
        """(J, 3) bool: which axis-angle components may move (frozen ones read as 0)."""
        return self._dof_masks

    @property
    def rotvec_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(θ_min, θ_max), each (J, 3) float64, radians."""
        return self._rotvec_min, self._rotvec_max

    @property
    def bone_scale_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(α_min, α_max), each (J,) float64."""
        return self._bone_scale_min, self._bone_scale_max

    @property
    def bone_groups(self) -> dict[str, tuple[str, ...]]:
        """Symmetry groups sharing one bone scale: group name → joint names."""
        return {
            name: tuple(self._joint_names[j] for j in np.flatnonzero(self._bone_groups == g))
            for g, name in enumerate(self._bone_group_names)
        }

    @property
    def bone_group_index(self) -> np.ndarray:
        """(J,) int64: group of each joint's bone scale, -1 for a fixed scale of 1."""
        return self._bone_groups

    @property
    def n_free_params(self) -> int:
        """Free parameters of one frame: free rotation components + bone-scale groups + 3 + 1."""
        return self._n_free_params

    @property
    def n_joints(self) -> int:
        """J."""
        return len(self._joint_names)

    @property
    def n_vertices(self) -> int:
        """N."""
        return int(self._rest_vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """F."""
        return int(self._faces.shape[0])

    @property
    def n_keypoints(self) -> int:
        """K."""
        return len(self._keypoints)

    def joint_index(self, name: str) -> int:
        """Index of the joint named ``name``."""
        try:
            return self._joint_names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r}; joints are {list(self._joint_names)}") from None

    def __repr__(self) -> str:
        return (
            f"BodyModel(J={self.n_joints}, N={self.n_vertices}, F={self.n_faces}, "
            f"K={self.n_keypoints}, free params={self.n_free_params})"
        )

    # ----------------------------------------------------------------- posing
    def rest_params(self, n_frames: int = 1) -> Params:
        """Parameters that give the rest pose in every frame: α = 1, θ = 0, γ = 0, σ = 1."""
        if n_frames < 0:
            raise ValueError(f"n_frames must be >= 0, got {n_frames}")
        return Params(
            bone_scales=np.ones(self.n_joints),
            rotvecs=np.zeros((n_frames, self.n_joints, 3)),
            translations=np.zeros((n_frames, 3)),
            scale=1.0,
        )

    def pose(
        self,
        params: Params,
        *,
        vertices: bool = True,
        joints: bool = True,
        keypoints: bool = True,
        n_threads: Optional[int] = None,
    ) -> PosedModel:
        """Poses the model for every frame of ``params``.

        Returns:
            vertices (T, N, 3), joints (T, J, 3), keypoints (T, K, 3): float64, metres, world
            frame; those not asked for are ``None``. Keypoints alone never skin the mesh.
        """
        v, j, k = self._native.pose(
            params.bone_scales,
            params.rotvecs,
            params.translations,
            params.scale,
            vertices=vertices,
            joints=joints,
            keypoints=keypoints,
            n_threads=n_threads,
        )
        return PosedModel(v, j, k)

    def pose_vjp(
        self,
        params: Params,
        *,
        d_vertices: Optional[np.ndarray] = None,
        d_joints: Optional[np.ndarray] = None,
        d_keypoints: Optional[np.ndarray] = None,
        n_threads: Optional[int] = None,
    ) -> Params:
        """Gradient of a scalar loss L of the posed model, given its cotangents.

        Args:
            d_vertices: (T, N, 3) ∂L/∂vertices, or None.
            d_joints: (T, J, 3) ∂L/∂joints, or None.
            d_keypoints: (T, K, 3) ∂L/∂keypoints, or None.

        Returns:
            ∂L/∂params as a :class:`Params`. Frozen rotation components get 0; each bone scale
            gets the derivative with respect to its group's shared value (0 for fixed scales).
        """

        def cotangent(a: Optional[np.ndarray], name: str) -> Optional[np.ndarray]:
            if a is None:
                return None
            a = np.ascontiguousarray(a, dtype=np.float64)
            if a.ndim != 3:
                raise ShapeError(f"{name} must be (T, *, 3), got shape {a.shape}")
            return a

        db, dr, dt, ds = self._native.pose_vjp(
            params.bone_scales,
            params.rotvecs,
            params.translations,
            params.scale,
            d_vertices=cotangent(d_vertices, "d_vertices"),
            d_joints=cotangent(d_joints, "d_joints"),
            d_keypoints=cotangent(d_keypoints, "d_keypoints"),
            n_threads=n_threads,
        )
        return Params(bone_scales=db, rotvecs=dr, translations=dt, scale=ds)

    def rotvecs_from_local_rotations(self, quaternions_xyzw: np.ndarray) -> np.ndarray:
        """(J, 3) rotation vectors that pose the model like glTF node rotations (J, 4) x, y, z, w."""
        return self._native.rotvecs_from_local_rotations(np.ascontiguousarray(quaternions_xyzw, dtype=np.float64))


def _rebuild_model(recipe: tuple[tuple[object, ...], ...]) -> BodyModel:
    """Replays the steps that made a model (see ``BodyModel.__reduce__``)."""
    model: Optional[BodyModel] = None
    for step in recipe:
        kind = step[0]
        if kind == "load":
            model = BodyModel.load(step[1])  # type: ignore[arg-type]
        elif kind == "bytes":
            model = BodyModel.from_bytes(step[1], step[2])  # type: ignore[arg-type]
        elif kind == "builtin":
            model = BodyModel.builtin(step[1])  # type: ignore[arg-type]
        elif kind == "keypoints" and model is not None:
            model = model.with_keypoints(json.loads(step[1]))  # type: ignore[arg-type]
        else:
            raise ValueError(f"cannot rebuild a model from the step {kind!r}")
    if model is None:
        raise ValueError("an empty model recipe")
    return model
