"""Keypoint maps: a tool's body-part names → the model's keypoints (or new keypoints on the mesh).

A map is a small TOML file::

    # keypoint_map.toml
    ignore = ["tailtip_ext"]      # body parts of the file dropped on purpose

    [keypoints]
    snout = "nose"                # a keypoint the model has
    leftear = "ear_l"

    [keypoints.spine_mid]         # a new keypoint on the mesh, named after the body part
    joint = "thoracic"            # ... at a joint, or
    # vertices = [12, 13, 14]     # ... at the centroid of rest-mesh vertices
    # name = "mid_back"           # optional: the new keypoint's name (default: the body part's)

Every body part of a file must be mapped or listed in ``ignore``; a map key or ``ignore`` entry
that is no body part of the file, a target the model lacks, two body parts on one keypoint and
a new keypoint whose name the model already has are errors (:class:`KeypointMapError`) that list
the valid names. With no map (``None``), the file's names must be the model's keypoint names.

:meth:`KeypointMap.apply` returns the model with the new keypoints appended to its own (in map
order) and the table's points as (T, K_model, 3) in that model's keypoint order; keypoints no
body part maps to are NaN with confidence 0.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Mapping, NamedTuple, Optional, Sequence, Union

import numpy as np

from armo.errors import KeypointMapError

if TYPE_CHECKING:
    from armo.body_model import BodyModel
    from armo.keypoint_files.table import KeypointTable

__all__ = ["KeypointMap", "KeypointTarget", "MappedKeypoints", "map_keypoints"]

PathLike = Union[str, "os.PathLike[str]"]


@dataclass(frozen=True)
class KeypointTarget:
    """What one body part maps to: the model keypoint ``name``; when ``joint`` or ``vertices``
    is set, a new keypoint so defined on the mesh."""

    name: str
    joint: Optional[str] = None
    vertices: Optional[tuple[int, ...]] = None

    @property
    def is_new(self) -> bool:
        return self.joint is not None or self.vertices is not None

    def definition(self) -> dict:
        """The entry :meth:`armo.BodyModel.with_keypoints` takes."""
        if self.joint is not None:
            return {"name": self.name, "joint": self.joint}
        return {"name": self.name, "vertices": list(self.vertices or ())}


class MappedKeypoints(NamedTuple):
    """A table on the model: ``model`` (with any new keypoints), ``keypoints`` (T, K, 3) in
    ``model.keypoint_names`` order, ``names`` (= ``model.keypoint_names``), ``frame_indices``."""

    model: "BodyModel"
    keypoints: np.ndarray
    names: tuple[str, ...]
    frame_indices: np.ndarray


@dataclass(frozen=True)
class KeypointMap:
    """Body-part name → :class:`KeypointTarget`, plus body parts ignored on purpose."""

    keypoints: Mapping[str, KeypointTarget]
    ignore: tuple[str, ...] = ()
    source: str = "keypoint map"

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: PathLike) -> KeypointMap:
        """Reads a TOML map (format in the module's documentation)."""
        import tomllib

        file = Path(path)
        if not file.is_file():
            raise KeypointMapError(f"keypoint map {file} does not exist")
        try:
            document = tomllib.loads(file.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise KeypointMapError(f"keypoint map {file} is not valid TOML ({error})") from error
        return cls.from_dict(document, source=str(file))

    @classmethod
    def from_dict(cls, document: Mapping[str, object], *, source: str = "keypoint map") -> KeypointMap:
        """A map from the parsed TOML (or an equivalent dict)."""
        if not isinstance(document, Mapping):
            raise KeypointMapError(f"{source}: a keypoint map must be a table, got {type(document).__name__}")
        unknown = sorted(set(document) - {"keypoints", "ignore"})
        if unknown:
            raise KeypointMapError(f"{source}: unknown keys {unknown}; a keypoint map has 'keypoints' and 'ignore'")
        table = document.get("keypoints", {})
        if not isinstance(table, Mapping):
            raise KeypointMapError(f"{source}: 'keypoints' must be a table of body part = target, got {table!r}")
        targets: dict[str, KeypointTarget] = {}
        for part, value in table.items():
            targets[str(part)] = _target(source, str(part), value)
        ignore = document.get("ignore", [])
        if not isinstance(ignore, (list, tuple)) or not all(isinstance(n, str) for n in ignore):
            raise KeypointMapError(f"{source}: 'ignore' must be a list of body-part names, got {ignore!r}")
        repeated = sorted({n for n in ignore if list(ignore).count(n) > 1})
        if repeated:
            raise KeypointMapError(f"{source}: 'ignore' lists {repeated} more than once")
        both = sorted(set(ignore) & set(targets))
        if both:
            raise KeypointMapError(f"{source}: body parts {both} are both mapped and ignored")
        by_target: dict[str, list[str]] = {}
        for part, target in targets.items():
            by_target.setdefault(target.name, []).append(part)
        shared = {t: parts for t, parts in by_target.items() if len(parts) > 1}
        if shared:
            detail = "; ".join(f"{parts} -> {t!r}" for t, parts in shared.items())
            raise KeypointMapError(f"{source}: several body parts map to one keypoint: {detail}")
        return cls(keypoints=targets, ignore=tuple(ignore), source=source)

    # ------------------------------------------------------------------ use
    def model_for(self, model: "BodyModel") -> "BodyModel":
        """``model`` with this map's new keypoints appended (``model`` itself when there are none)."""
        existing = list(model.keypoint_names)
        new = [t for t in self.keypoints.values() if t.is_new]
        missing = sorted(t.name for t in self.keypoints.values() if not t.is_new and t.name not in existing)
        if missing:
            raise KeypointMapError(
                f"{self.source}: targets {missing} are not keypoints of the model; the model has "
                f"{existing} (or define a new keypoint: [keypoints.<body part>] joint = ... / vertices = [...])"
            )
        clash = sorted(t.name for t in new if t.name in existing)
        if clash:
            raise KeypointMapError(
                f"{self.source}: new keypoints {clash} are named like keypoints the model already has; "
                f"map to them by name (part = \"{clash[0]}\") or give the new one another name = ..."
            )
        if not new:
            return model
        joints = list(model.joint_names)
        n_vertices = int(model.rest_vertices.shape[0])
        for t in new:
            if t.joint is not None and t.joint not in joints:
                raise KeypointMapError(f"{self.source}: new keypoint {t.name!r}: no joint {t.joint!r}; the model's joints are {joints}")
            if t.vertices is not None:
                bad = [v for v in t.vertices if not 0 <= v < n_vertices]
                if bad:
                    raise KeypointMapError(
                        f"{self.source}: new keypoint {t.name!r}: vertices {bad} out of range; the model has {n_vertices} vertices (0..{n_vertices - 1})"
                    )
        definitions = [d.entry() for d in model.keypoints] + [t.definition() for t in new]
        return model.with_keypoints(definitions)

    def check(self, names: Sequence[str], *, where: str = "the file") -> None:
        """Errors unless every body part of ``names`` is mapped or ignored and every map key and
        ignored name is one of ``names``."""
        names = list(names)
        unknown = [n for n in self.keypoints if n not in names]
        if unknown:
            raise KeypointMapError(f"{self.source}: body parts {unknown} are not in {where}, which has {names}")
        unknown_ignored = [n for n in self.ignore if n not in names]
        if unknown_ignored:
            raise KeypointMapError(f"{self.source}: ignored body parts {unknown_ignored} are not in {where}, which has {names}")
        unmapped = [n for n in names if n not in self.keypoints and n not in self.ignore]
        if unmapped:
            raise KeypointMapError(
                f"{self.source}: body parts {unmapped} of {where} are neither mapped nor ignored; map them "
                f"under [keypoints] or add them to ignore = [...]"
            )

    def apply(self, table: "KeypointTable", model: "BodyModel") -> MappedKeypoints:
        """``table`` on ``model``: the model with the map's new keypoints, and (T, K, 3) points in
        its keypoint order (keypoints no body part maps to: NaN, confidence 0)."""
        self.check(table.names, where=table.source or "the table")
        mapped_model = self.model_for(model)
        order = list(mapped_model.keypoint_names)
        out = np.full((table.n_frames, len(order), 3), np.nan)
        out[..., 2] = 0.0
        for part, target in self.keypoints.items():
            out[:, order.index(target.name)] = table.keypoints[:, table.names.index(part)]
        return MappedKeypoints(mapped_model, out, tuple(order), np.asarray(table.frame_indices))


def map_keypoints(table: "KeypointTable", model: "BodyModel", keypoint_map: Optional[KeypointMap] = None) -> MappedKeypoints:
    """:meth:`KeypointMap.apply`, or with ``keypoint_map=None`` the identity: the table's names
    must be keypoints of the model."""
    if keypoint_map is not None:
        return keypoint_map.apply(table, model)
    model_names = list(model.keypoint_names)
    foreign = [n for n in table.names if n not in model_names]
    if foreign:
        raise KeypointMapError(
            f"{table.source}: body parts {foreign} are not keypoints of the model, which has {model_names}; "
            f"give a keypoint map (TOML [keypoints] part = \"model keypoint\", ignore = [...])"
        )
    identity = KeypointMap({n: KeypointTarget(n) for n in table.names}, source="identity map (no keypoint map given)")
    return identity.apply(table, model)


def _target(source: str, part: str, value: object) -> KeypointTarget:
    where = f"{source}: keypoints.{part}"
    if isinstance(value, str):
        if not value:
            raise KeypointMapError(f"{where}: empty target name")
        return KeypointTarget(value)
    if not isinstance(value, Mapping):
        raise KeypointMapError(
            f"{where}: a target is a model keypoint name (string) or a table with joint = \"...\" or "
            f"vertices = [...], got {value!r}"
        )
    extra = sorted(set(value) - {"joint", "vertices", "name"})
    if extra:
        raise KeypointMapError(f"{where}: unknown keys {extra}; a new keypoint has joint or vertices, and optionally name")
    if ("joint" in value) == ("vertices" in value):
        raise KeypointMapError(f"{where}: a new keypoint needs exactly one of joint = \"...\" or vertices = [...]")
    name = value.get("name", part)
    if not isinstance(name, str) or not name:
        raise KeypointMapError(f"{where}.name must be a non-empty string, got {name!r}")
    if "joint" in value:
        joint = value["joint"]
        if not isinstance(joint, str) or not joint:
            raise KeypointMapError(f"{where}.joint must be a joint name (string), got {joint!r}")
        return KeypointTarget(name, joint=joint)
    vertices = value["vertices"]
    if (
        not isinstance(vertices, (list, tuple))
        or not vertices
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in vertices)
    ):
        raise KeypointMapError(f"{where}.vertices must be a non-empty list of vertex indices, got {vertices!r}")
    if len(set(vertices)) != len(vertices):
        raise KeypointMapError(f"{where}.vertices repeats an index: {list(vertices)}")
    return KeypointTarget(name, vertices=tuple(int(v) for v in vertices))
