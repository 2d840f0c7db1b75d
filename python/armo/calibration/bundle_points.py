"""Refining a rig's extrinsics on keypoint detections (bundle adjustment on the points themselves).

:func:`refine_with_detections` is aniposelib's ``CameraGroup.bundle_adjust_iter`` idea, in armo's
units and conventions:

1. pick a seeded random subset of ``n_points`` points seen by ≥ ``min_views`` cameras;
2. per iteration, with a threshold shrinking geometrically from ``threshold_px`` to
   ``min_threshold_px``: re-estimate each camera 1..C−1 by RANSAC PnP on the points the other
   cameras triangulate (kept only where it lowers that camera's median error: this fixes cameras
   that are grossly off, whose views a local adjustment would reject as outliers); triangulate the
   subset with the current group (robust triangulation, that threshold), keep the inlier views of points with ≥ 2 inliers, and jointly optimise the
   rotvec and translation of cameras 1..C−1 (optionally a focal-length factor of every camera)
   and the 3D points (``scipy.optimize.least_squares``, Huber loss of scale = the threshold,
   sparse Jacobian structure: each residual depends on one camera and one point);
3. report the median reprojection error of the subset before and after, over all views and
   over the triangulation's inliers.

Gauge: camera 0 keeps its pose (the world frame is unchanged), and the free global scale (points
and cameras scaled about camera 0's centre reproject identically) is fixed by keeping the mean
distance of the other camera centres from camera 0's centre as it was: units stay metres, the
rig's size stays that of the input calibration. Intrinsics other than the focal factor, and all
distortion coefficients, are kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from armo.calibration.calibrate import _rodrigues
from armo.cameras import Camera, CameraGroup
from armo.errors import CalibrationError, InvalidValueError, ShapeError

__all__ = ["RefinementReport", "refine_with_detections"]


@dataclass(frozen=True)
class RefinementReport:
    """What :func:`refine_with_detections` did, on its subset of points (pixels).

    Attributes:
        median_all_before_px / median_all_after_px: median reprojection error over every
            detected view of the triangulated subset, with the input / refined group.
        median_inliers_before_px / median_inliers_after_px: the same over the triangulation's
            inlier views (threshold ``threshold_px``).
        n_points: points in the subset.
        n_observations: views used by each iteration's bundle adjustment.
        thresholds_px: each iteration's threshold (and Huber scale).
        focal_scale: per camera, fitted fx, fy factor (1.0 without ``refine_intrinsics``).
    """

    median_all_before_px: float
    median_all_after_px: float
    median_inliers_before_px: float
    median_inliers_after_px: float
    n_points: int
    n_observations: list[int] = field(default_factory=list)
    thresholds_px: list[float] = field(default_factory=list)
    focal_scale: list[float] = field(default_factory=list)

    def __str__(self) -> str:
        return (
            f"median reprojection error over {self.n_points} points: all views {self.median_all_before_px:.2f} → "
            f"{self.median_all_after_px:.2f} px, inliers {self.median_inliers_before_px:.2f} → {self.median_inliers_after_px:.2f} px"
        )


def _project(matrices: np.ndarray, distortions: np.ndarray, points_in_camera: np.ndarray) -> np.ndarray:
    """OpenCV's rational model with skew, per observation: (N, 3, 3), (N, 8), (N, 3) → (N, 2)."""
    k1, k2, p1, p2, k3, k4, k5, k6 = distortions.T
    x = points_in_camera[:, 0] / points_in_camera[:, 2]
    y = points_in_camera[:, 1] / points_in_camera[:, 2]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    u = matrices[:, 0, 0] * xd + matrices[:, 0, 1] * yd + matrices[:, 0, 2]
    v = matrices[:, 1, 1] * yd + matrices[:, 1, 2]
    return np.stack([u, v], axis=1)


def _observations(pixels: np.ndarray) -> np.ndarray:
    """(C, N, 2) pixels → (C, N, 3) with confidence 1 where finite, 0 where missing."""
    finite = np.all(np.isfinite(pixels), axis=-1, keepdims=True)
    return np.concatenate([np.where(finite, pixels, np.nan), finite.astype(np.float64)], axis=-1)


def _medians(group: CameraGroup, pixels: np.ndarray, threshold_px: float) -> tuple[float, float]:
    result = group.triangulate_with_errors(_observations(pixels), threshold_px=threshold_px)
    errors = result.reprojection_errors_px
    seen = np.all(np.isfinite(pixels), axis=-1)
    errors_all = np.where(np.isfinite(errors), errors, np.inf)  # a detected view that cannot reproject counts as far off
    all_median = float(np.median(errors_all[seen])) if seen.any() else float("nan")
    inliers = result.inliers & np.isfinite(errors)
    inlier_median = float(np.median(errors[inliers])) if inliers.any() else float("nan")
    return all_median, inlier_median


def _centres(rotvecs: np.ndarray, translations: np.ndarray) -> np.ndarray:
    rotations = _rodrigues(rotvecs)
    return -np.einsum("cji,cj->ci", rotations, translations)


def _view_errors(camera: Camera, points: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    projected = camera.project(points)
    errors = np.linalg.norm(projected - pixels, axis=-1)
    return np.where(np.isfinite(errors), errors, np.inf)


def _resect(group: CameraGroup, pixels: np.ndarray, threshold_px: float, rotvecs: np.ndarray, translations: np.ndarray) -> None:
    """Per camera 1..C−1, in place: re-estimates its pose by RANSAC PnP (``cv2.solvePnPRansac``)
    on the points the other cameras triangulate, keeping the new pose only where it lowers the
    median error of the camera's detected views. Grossly wrong cameras, which the local bundle
    adjustment cannot pull in (their views are all outliers), are fixed here."""
    import cv2

    observations = _observations(pixels)
    for c in range(1, len(group)):
        detected = np.all(np.isfinite(pixels[c]), axis=-1)
        if detected.sum() < 6:
            continue
        others = observations.copy()
        others[c, :, :2] = np.nan
        others[c, :, 2] = 0.0
        triangulation = group.triangulate_with_errors(others, threshold_px=threshold_px)
        usable = detected & np.all(np.isfinite(triangulation.points), axis=-1) & (triangulation.inliers.sum(axis=0) >= 2)
        if usable.sum() < 6:
            continue
        points, seen_px = triangulation.points[usable], pixels[c, usable]
        camera = group[c]
        found, rvec, tvec, _ = cv2.solvePnPRansac(
            points, seen_px, camera.matrix, camera.distortion,
            rvec=camera.rotvec_camera_from_world.copy().reshape(3, 1), tvec=camera.translation_camera_from_world_m.copy().reshape(3, 1),
            useExtrinsicGuess=True, reprojectionError=threshold_px, iterationsCount=500, confidence=0.999,
        )
        if not found or not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
            continue
        candidate = Camera(camera.name, camera.image_size_px, camera.matrix, camera.distortion, rvec.reshape(3), tvec.reshape(3))
        if np.median(_view_errors(candidate, points, seen_px)) < np.median(_view_errors(camera, points, seen_px)):
            rotvecs[c], translations[c] = rvec.reshape(3), tvec.reshape(3)


def refine_with_detections(
    group: CameraGroup,
    points_2d: np.ndarray,
    *,
    n_points: int = 3000,
    n_iterations: int = 4,
    threshold_px: float = 15.0,
    min_threshold_px: float = 3.0,
    min_views: int = 3,
    refine_intrinsics: bool = False,
    max_nfev: int = 50,
    seed: int = 0,
) -> tuple[CameraGroup, RefinementReport]:
    """Bundle-adjusts ``group``'s extrinsics (and 3D points) on keypoint detections (module doc).

    Args:
        group: the rig to refine (its intrinsics and distortion are kept, unless
            ``refine_intrinsics``, which fits one fx, fy factor per camera).
        points_2d: (C, P, 2) pixels, NaN where a camera did not detect the point.
        n_points: size of the seeded random subset of points (all of them if fewer are well seen).
        n_iterations: triangulate-then-adjust rounds.
        threshold_px: the first round's inlier threshold and Huber scale, pixels; also the
            threshold of the before/after triangulations in the report.
        min_threshold_px: the last round's threshold (geometric schedule in between).
        min_views: points detected by fewer cameras are not sampled (≥ 2).
        refine_intrinsics: also fit a focal-length factor per camera.
        max_nfev: each round's ``least_squares`` evaluation budget.
        seed: the subset's random seed.

    Returns:
        ``(refined group, RefinementReport)``; the group's metadata is the input's plus
        ``refined_with_detections`` (the report's medians).

    Raises:
        ShapeError: ``points_2d`` not (C, P, 2) with C = ``len(group)``.
        InvalidValueError: a bad option (``n_points`` < 1, thresholds ≤ 0, ``min_views`` < 2...).
        CalibrationError: fewer than 2 cameras, no point seen by ``min_views`` cameras, fewer than
            2 cameras seeing the sampled points, or a round left without inlier points.
    """
    from scipy.optimize import least_squares
    from scipy.sparse import coo_matrix

    n_cameras = len(group)
    points_2d = np.asarray(points_2d, dtype=np.float64)
    if points_2d.ndim != 3 or points_2d.shape[0] != n_cameras or points_2d.shape[2] != 2:
        raise ShapeError(f"points_2d has shape {points_2d.shape}, expected ({n_cameras}, P, 2): cameras, points, pixel x y")
    if n_cameras < 2:
        raise CalibrationError(f"refining a calibration on detections needs at least 2 cameras, the group has {n_cameras}")
    if int(n_points) < 1 or int(n_iterations) < 1 or int(max_nfev) < 1:
        raise InvalidValueError(f"n_points, n_iterations and max_nfev must be ≥ 1, got {n_points}, {n_iterations}, {max_nfev}")
    if not (np.isfinite(threshold_px) and np.isfinite(min_threshold_px) and 0 < min_threshold_px <= threshold_px):
        raise InvalidValueError(f"need 0 < min_threshold_px ≤ threshold_px, got {min_threshold_px}, {threshold_px}")
    if int(min_views) < 2:
        raise InvalidValueError(f"min_views must be ≥ 2 (a point needs two views to triangulate), got {min_views}")

    seen = np.all(np.isfinite(points_2d), axis=-1)  # (C, P)
    well_seen = np.flatnonzero(seen.sum(axis=0) >= int(min_views))
    if well_seen.size == 0:
        raise CalibrationError(f"no point of the {points_2d.shape[1]} is detected by ≥ {min_views} cameras")
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(well_seen, size=min(int(n_points), well_seen.size), replace=False))
    pixels = points_2d[:, chosen]
    cameras_seeing = int(np.count_nonzero(seen[:, chosen].any(axis=1)))
    if cameras_seeing < 2:
        raise CalibrationError(f"the sampled points are seen by {cameras_seeing} camera(s); refining needs at least 2")

    matrices = np.stack([c.matrix for c in group])
    distortions = np.stack([c.distortion for c in group])
    rotvecs = np.stack([c.rotvec_camera_from_world for c in group]).copy()
    translations = np.stack([c.translation_camera_from_world_m for c in group]).copy()
    centres_before = _centres(rotvecs, translations)
    spread_before = float(np.mean(np.linalg.norm(centres_before[1:] - centres_before[0], axis=1)))
    focal = np.ones(n_cameras)

    def current_group() -> CameraGroup:
        cameras = []
        for c, camera in enumerate(group):
            matrix = matrices[c].copy()
            matrix[0, :2] *= focal[c]
            matrix[1, 1] *= focal[c]
            cameras.append(Camera(camera.name, camera.image_size_px, matrix, distortions[c], rotvecs[c], translations[c]))
        return CameraGroup(cameras, metadata=group.metadata)

    all_before, inliers_before = _medians(group, pixels, threshold_px)
    thresholds = np.geomspace(threshold_px, min_threshold_px, int(n_iterations))
    n_observations: list[int] = []
    n_free = n_cameras - 1
    n_focal = n_cameras if refine_intrinsics else 0
    for threshold in thresholds:
        _resect(current_group(), pixels, float(threshold), rotvecs, translations)
        triangulation = current_group().triangulate_with_errors(_observations(pixels), threshold_px=float(threshold))
        inliers = triangulation.inliers & np.isfinite(triangulation.reprojection_errors_px)
        good = (inliers.sum(axis=0) >= 2) & np.all(np.isfinite(triangulation.points), axis=-1)
        inliers &= good[None]
        cam_idx, point_col = np.nonzero(inliers)
        if cam_idx.size == 0 or np.unique(cam_idx).size < 2:
            raise CalibrationError(
                f"no point reprojects within {threshold:.2f} px in 2 or more cameras; the calibration is too far off "
                "for these detections (raise threshold_px)"
            )
        used_points = np.flatnonzero(good)
        point_index = np.full(pixels.shape[1], -1)
        point_index[used_points] = np.arange(used_points.size)
        pt_idx = point_index[point_col]
        observed = pixels[cam_idx, point_col]
        n_obs, n_pts = cam_idx.size, used_points.size
        n_observations.append(int(n_obs))
        off_focal = 6 * n_free
        off_points = off_focal + n_focal

        def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            cams = np.concatenate([np.concatenate([rotvecs[:1], translations[:1]], axis=1), x[:off_focal].reshape(n_free, 6)])
            scale = np.exp(x[off_focal:off_points]) if n_focal else np.ones(n_cameras)
            return cams[:, :3], cams[:, 3:], scale, x[off_points:].reshape(n_pts, 3)

        def residuals(x: np.ndarray) -> np.ndarray:
            r, t, scale, points = unpack(x)
            in_camera = np.einsum("nij,nj->ni", _rodrigues(r)[cam_idx], points[pt_idx]) + t[cam_idx]
            k = matrices[cam_idx].copy()
            k[:, 0, :2] *= scale[cam_idx, None]
            k[:, 1, 1] *= scale[cam_idx]
            return (_project(k, distortions[cam_idx], in_camera) - observed).reshape(-1)

        # sparsity: rows 2n, 2n+1 depend on camera cam_idx[n] (6, unless camera 0; + 1 focal) and point pt_idx[n] (3)
        rows, cols = [], []
        obs = np.arange(n_obs)
        moving = cam_idx > 0
        for j in range(6):
            rows.append(obs[moving])
            cols.append((cam_idx[moving] - 1) * 6 + j)
        if n_focal:
            rows.append(obs)
            cols.append(off_focal + cam_idx)
        for j in range(3):
            rows.append(obs)
            cols.append(off_points + pt_idx * 3 + j)
        rows_all = np.concatenate(rows)
        cols_all = np.concatenate(cols)
        sparsity = coo_matrix(
            (np.ones(2 * rows_all.size, dtype=np.int8), (np.concatenate([2 * rows_all, 2 * rows_all + 1]), np.tile(cols_all, 2))),
            shape=(2 * n_obs, off_points + 3 * n_pts),
        ).tocsr()
        sparsity.data[:] = 1

        x0 = np.concatenate(
            [
                np.concatenate([rotvecs[1:], translations[1:]], axis=1).reshape(-1),
                np.log(focal) if n_focal else np.zeros(0),
                triangulation.points[used_points].reshape(-1),
            ]
        )
        solution = least_squares(
            residuals, x0, jac_sparsity=sparsity, loss="huber", f_scale=float(threshold), x_scale=1.0,
            method="trf", tr_solver="lsmr", max_nfev=int(max_nfev), xtol=1e-12, ftol=1e-10,
        )
        r, t, scale, _ = unpack(solution.x)
        # gauge: keep camera 0 and the mean distance of the other centres from camera 0's centre
        centres = _centres(r, t)
        spread = float(np.mean(np.linalg.norm(centres[1:] - centres[0], axis=1)))
        s = spread_before / spread if spread > 0 else 1.0
        c0 = centres[0]
        rotations = _rodrigues(r)
        t = s * t + (s - 1) * np.einsum("cij,j->ci", rotations, c0)
        t[0] = translations[0]
        rotvecs, translations = r.copy(), t
        rotvecs[0] = group[0].rotvec_camera_from_world
        focal = scale.copy()

    refined = current_group()
    all_after, inliers_after = _medians(refined, pixels, threshold_px)
    report = RefinementReport(
        median_all_before_px=all_before,
        median_all_after_px=all_after,
        median_inliers_before_px=inliers_before,
        median_inliers_after_px=inliers_after,
        n_points=int(chosen.size),
        n_observations=n_observations,
        thresholds_px=[float(v) for v in thresholds],
        focal_scale=[float(v) for v in focal],
    )
    metadata = dict(group.metadata)
    metadata["refined_with_detections"] = {
        "median_all_before_px": all_before,
        "median_all_after_px": all_after,
        "n_points": int(chosen.size),
    }
    return CameraGroup(refined, metadata=metadata), report
