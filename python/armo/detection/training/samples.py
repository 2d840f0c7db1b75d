"""Labelled images for training and measuring detectors: renders of the synthetic world, a
DeepLabCut project's labelled frames, COCO keypoint files. Needs no PyTorch.

Every source gives :class:`LabelledImages`: grey (N, H, W) uint8 images of one size, (N, K, 2)
keypoints in pixels (OpenCV's convention; NaN where unlabelled), (N, K) visibility and, for
renders, (N, H, W) true class masks.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from armo.errors import DetectorInputError

__all__ = ["LabelledImages", "rendered_images", "deeplabcut_labelled_frames", "coco_keypoints", "left_right_pairs"]


@dataclass(frozen=True)
class LabelledImages:
    images: np.ndarray
    keypoints_px: np.ndarray
    visible: np.ndarray
    names: tuple[str, ...]
    masks: Optional[np.ndarray] = None
    source: str = ""

    def __len__(self) -> int:
        return len(self.images)

    @classmethod
    def concatenate(cls, parts: Sequence["LabelledImages"], source: str) -> "LabelledImages":
        """One set of several with the same keypoint names and image size (masks kept only if
        every part has them)."""
        first = parts[0]
        for part in parts[1:]:
            if part.names != first.names or part.images.shape[1:] != first.images.shape[1:]:
                raise DetectorInputError(
                    f"{first.source} ({first.names}, {first.images.shape[2]}x{first.images.shape[1]} px) and {part.source} "
                    f"({part.names}, {part.images.shape[2]}x{part.images.shape[1]} px) differ in keypoints or image size; "
                    f"train on one")
        masks = np.concatenate([p.masks for p in parts]) if all(p.masks is not None for p in parts) else None
        return cls(np.concatenate([p.images for p in parts]), np.concatenate([p.keypoints_px for p in parts]),
                   np.concatenate([p.visible for p in parts]), first.names, masks, source)

    def subset(self, index: np.ndarray) -> "LabelledImages":
        return LabelledImages(self.images[index], self.keypoints_px[index], self.visible[index], self.names,
                              None if self.masks is None else self.masks[index], self.source)

    def split(self, held_out_fraction: float, seed: int = 0) -> tuple["LabelledImages", "LabelledImages"]:
        """A random split into (training, held out); at least one image on each side."""
        if len(self) < 2:
            raise DetectorInputError(f"{self.source}: {len(self)} labelled image(s); a held-out split needs at least 2")
        order = np.random.default_rng(seed).permutation(len(self))
        n_held = min(len(self) - 1, max(1, int(round(held_out_fraction * len(self)))))
        return self.subset(np.sort(order[n_held:])), self.subset(np.sort(order[:n_held]))


def left_right_pairs(names: Sequence[str]) -> list[int]:
    """For each keypoint, the index of its mirror partner ("left_ear" ↔ "right_ear",
    "leftear" ↔ "rightear"), or its own index."""
    index = {n: i for i, n in enumerate(names)}
    partner = []
    for i, n in enumerate(names):
        other = n.replace("left", "\0").replace("right", "left").replace("\0", "right")
        partner.append(index.get(other, i))
    return partner


def _grey(image: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def rendered_images(n_sessions: int, frames_per_session: int, *, seed: int = 0, lick_tube: bool = True,
                    views: Optional[Sequence[int]] = None) -> LabelledImages:
    """Infrared renders of ``n_sessions`` synthetic sessions (each its own mouse shape, camera
    placement and motion; frames 0.1 s apart), every view, with their true keypoints and masks."""
    import armo.synth

    parts = []
    for s in range(n_sessions):
        session = armo.synth.make_session(frames_per_session, seed=seed + s, images=True, lick_tube=lick_tube, fps=10.0)
        pixels, seen = session.projected_keypoints()
        chosen = list(range(len(session.views))) if views is None else list(views)
        kp = pixels[:, chosen].reshape(-1, *pixels.shape[2:])
        vis = seen[:, chosen].reshape(-1, seen.shape[2])
        kp[~vis] = np.nan
        parts.append(LabelledImages(session.images[:, chosen].reshape(-1, *session.images.shape[2:]), kp, vis,
                                    tuple(k.name for k in session.model.keypoints),
                                    session.masks[:, chosen].reshape(-1, *session.masks.shape[2:]), f"session {seed + s}"))
    return LabelledImages.concatenate(parts, f"renders of {n_sessions} synthetic sessions from seed {seed}")


def deeplabcut_labelled_frames(project: Path) -> LabelledImages:
    """The labelled frames of a DeepLabCut project folder (``labeled-data/*/CollectedData_*.csv``
    with the images beside them; frames whose image is missing are skipped, and said so)."""
    import cv2
    import pandas as pd

    project = Path(project)
    tables = sorted(project.glob("labeled-data/*/CollectedData_*.csv"))
    if not tables:
        raise DetectorInputError(f"{project}: no labeled-data/*/CollectedData_*.csv; is it a DeepLabCut project folder?")
    images, keypoints, names, missing = [], [], None, 0
    size = None
    for table_path in tables:
        table = pd.read_csv(table_path, header=[0, 1, 2], index_col=0)
        parts = list(dict.fromkeys(table.columns.get_level_values(1)))
        if names is None:
            names = parts
        elif parts != names:
            raise DetectorInputError(f"{table_path}: body parts {parts} differ from {names} of {tables[0]}")
        for image_name, row in table.iterrows():
            path = project / str(image_name)
            if not path.is_file():
                path = table_path.parent / Path(str(image_name)).name
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
            if image is None:
                missing += 1
                continue
            image = _grey(cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if image.ndim == 3 else image)
            if size is not None and image.shape != size:
                raise DetectorInputError(f"{path}: {image.shape[1]}x{image.shape[0]} px after {size[1]}x{size[0]} px images; "
                                         f"train on frames of one size")
            size = image.shape
            images.append(image)
            keypoints.append(np.array([[row[(row.index[0][0], n, "x")], row[(row.index[0][0], n, "y")]] for n in names], float))
    if not images:
        raise DetectorInputError(f"{project}: none of the labelled frames' images exist beside their tables")
    kp = np.stack(keypoints)
    source = f"DeepLabCut project {project} ({len(images)} labelled frames" + (f"; {missing} without their image)" if missing else ")")
    return LabelledImages(np.stack(images), kp, np.isfinite(kp).all(axis=-1), tuple(names), None, source)


def coco_keypoints(annotations: Path, images_folder: Optional[Path] = None) -> LabelledImages:
    """A COCO keypoint file (``images``, ``annotations`` with ``keypoints`` [x, y, v]*K,
    ``categories[0].keypoints`` names); one annotated animal per image (the first); images
    that are missing are skipped, and said so, as in a DeepLabCut project.

    COCO keypoints are pixel indices (the top-left pixel's centre at 0; detectron2 adds 0.5 to
    reach its corner convention, mmpose and sleap-io take them as they are), which is OpenCV's
    convention: they are read unshifted. Visibility 1 (labelled, occluded) and 2 both count as
    labelled."""
    import cv2

    annotations = Path(annotations)
    try:
        document = json.loads(annotations.read_text())
        names = tuple(document["categories"][0]["keypoints"])
        files = {im["id"]: im["file_name"] for im in document["images"]}
        notes = document["annotations"]
    except (OSError, ValueError, KeyError, IndexError, TypeError) as error:
        raise DetectorInputError(f"{annotations}: not a COCO keypoint file ({error})") from None
    folder = Path(images_folder) if images_folder is not None else annotations.parent
    images, keypoints, visible, size, seen, missing = [], [], [], None, set(), 0
    for note in notes:
        if note["image_id"] in seen:
            continue
        seen.add(note["image_id"])
        if note["image_id"] not in files:
            raise DetectorInputError(f"{annotations}: annotation {note.get('id')} names image {note['image_id']}, "
                                     f"which the file's images do not list")
        path = folder / files[note["image_id"]]
        if not path.is_file():
            missing += 1
            continue
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise DetectorInputError(f"{annotations}: image {path} cannot be read")
        if size is not None and image.shape != size:
            raise DetectorInputError(f"{path}: {image.shape[1]}x{image.shape[0]} px after {size[1]}x{size[0]} px images")
        size = image.shape
        triples = np.asarray(note["keypoints"], float).reshape(-1, 3)
        if len(triples) != len(names):
            raise DetectorInputError(f"{annotations}: annotation {note.get('id')} has {len(triples)} keypoints, the category {len(names)}")
        labelled = triples[:, 2] > 0
        images.append(image)
        keypoints.append(np.where(labelled[:, None], triples[:, :2], np.nan))
        visible.append(labelled)
    if not images:
        raise DetectorInputError(f"{annotations}: no annotations with an image in {folder}"
                                 if missing else f"{annotations}: no annotations")
    source = f"COCO file {annotations} ({len(images)} annotated images" + (f"; {missing} without their image)" if missing else ")")
    return LabelledImages(np.stack(images), np.stack(keypoints), np.stack(visible), names, None, source)
