"""Calibrating a rig from board detections: intrinsics per camera, then bundle adjustment.

1. Intrinsics: ``cv2.calibrateCamera`` per camera on its views with enough corners, giving
   ``K``, ``k1 k2 p1 p2 k3`` and each view's board pose ``camera_from_board``.
2. Extrinsics: camera 0 is the world frame. Cameras are added breadth-first over the graph of
   cameras that saw the board in the same frame: ``camera_j_from_world =
   camera_j_from_board · (camera_i_from_board)⁻¹ · camera_i_from_world``, taking for each pair the
   frame whose candidate translation lies nearest the median of all candidates.
3. Board poses: ``world_from_board`` per frame from the camera that saw most corners.
4. Bundle adjustment (``scipy.optimize.least_squares``, Huber loss of scale ``f_scale_px``): the
   parameters are every camera's ``fx fy cx cy k1 k2 p1 p2 k3``, the rotvec and translation of
   cameras 1..C−1 (camera 0 stays the world frame) and of every board pose; the residuals are the
   pixel differences of every detected corner. Each residual depends on one camera and one board
   pose only, which the sparse Jacobian structure tells the solver.

Reprojection errors are reported per camera as RMS (``sqrt(mean(du² + dv²))``, OpenCV's
definition) and median of ``sqrt(du² + dv²)``, pixels.
"""

from __future__ import annotations

import glob
import re
from dataclasses import dataclass, field
from pathlib import Path
import argparse
from typing import Iterator, Mapping, Optional, Sequence, Union

import numpy as np

from armo.calibration.boards import Board, Detection
from armo.cameras import Camera, CameraGroup
from armo.errors import CalibrationError, CalibrationFileNotFoundError

__all__ = ["CalibrationResult", "calibrate_cameras", "detect_boards", "read_frames"]

_N_INTRINSICS = 9  # fx fy cx cy k1 k2 p1 p2 k3
_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


def _rodrigues(rotvecs: np.ndarray) -> np.ndarray:
    """(N, 3) radians → (N, 3, 3) rotation matrices."""
    angle = np.linalg.norm(rotvecs, axis=1)[:, None, None]
    k = np.zeros((rotvecs.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -rotvecs[:, 2], rotvecs[:, 1], -rotvecs[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = rotvecs[:, 2], -rotvecs[:, 1], rotvecs[:, 0]
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def _project(intrinsics: np.ndarray, points_in_camera: np.ndarray) -> np.ndarray:
    """OpenCV's model, vectorised: (N, 9) intrinsics, (N, 3) points → (N, 2) pixels."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = intrinsics.T
    x = points_in_camera[:, 0] / points_in_camera[:, 2]
    y = points_in_camera[:, 1] / points_in_camera[:, 2]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], axis=1)


def _transform(rotvec: np.ndarray, translation: np.ndarray) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, :3] = _rodrigues(np.asarray(rotvec, dtype=np.float64).reshape(1, 3))[0]
    transform[:3, 3] = np.asarray(translation).reshape(3)
    return transform


def _rotvec(transform: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.ascontiguousarray(transform[:3, :3]))[0].reshape(3)


@dataclass(frozen=True)
class CalibrationResult:
    """What :func:`calibrate_cameras` found.

    Attributes:
        cameras: the calibrated rig, metres, world frame = camera 0.
        rms_px: per camera name, RMS reprojection error after bundle adjustment, pixels.
        median_px: per camera name, median reprojection error, pixels.
        n_views: per camera name, board views used.
        n_corners: per camera name, corners used.
        world_from_board: per frame index, (4, 4) board pose, metres.
        initial_rms_px: per camera name, RMS before bundle adjustment (after per-camera intrinsics).
    """

    cameras: CameraGroup
    rms_px: dict[str, float]
    median_px: dict[str, float]
    n_views: dict[str, int]
    n_corners: dict[str, int]
    world_from_board: dict[int, np.ndarray] = field(repr=False)
    initial_rms_px: dict[str, float] = field(default_factory=dict)

    def table(self) -> str:
        """Per camera: reprojection errors, focal lengths, principal point, distortion, and the
        distance from the first camera (the baseline), as a plain-text table."""
        header = (f"{'camera':<12} {'views':>5} {'corners':>7} {'rms_px':>7} {'median_px':>9} {'fx_px':>8} {'fy_px':>8} "
                  f"{'cx_px':>7} {'cy_px':>7} {'k1':>8} {'k2':>8} {'p1':>8} {'p2':>8} {'k3':>8} {'baseline_mm':>11}")
        lines = [header]
        origin_m = self.cameras[0].position_m
        for camera in self.cameras:
            name = camera.name
            k1, k2, p1, p2, k3 = camera.distortion[:5]
            baseline_mm = 1000.0 * float(np.linalg.norm(camera.position_m - origin_m))
            lines.append(
                f"{name:<12} {self.n_views[name]:>5d} {self.n_corners[name]:>7d} {self.rms_px[name]:>7.3f} "
                f"{self.median_px[name]:>9.3f} {camera.matrix[0, 0]:>8.2f} {camera.matrix[1, 1]:>8.2f} "
                f"{camera.matrix[0, 2]:>7.2f} {camera.matrix[1, 2]:>7.2f} {k1:>8.4f} {k2:>8.4f} {p1:>8.5f} {p2:>8.5f} "
                f"{k3:>8.4f} {baseline_mm:>11.2f}"
            )
        return "\n".join(lines)


def _initial_extrinsics(
    names: Sequence[str], poses: list[dict[int, np.ndarray]]
) -> list[np.ndarray]:
    """camera_from_world (4, 4) per camera, breadth-first from camera 0 over shared frames."""
    n = len(poses)
    known: dict[int, np.ndarray] = {0: np.eye(4)}
    queue = [0]
    while queue:
        i = queue.pop(0)
        for j in range(n):
            if j in known:
                continue
            common = sorted(set(poses[i]) & set(poses[j]))
            if not common:
                continue
            candidates = [poses[j][f] @ np.linalg.inv(poses[i][f]) @ known[i] for f in common]
            translations = np.stack([c[:3, 3] for c in candidates])
            best = int(np.argmin(np.linalg.norm(translations - np.median(translations, axis=0), axis=1)))
            known[j] = candidates[best]
            queue.append(j)
    missing = [names[j] for j in range(n) if j not in known]
    if missing:
        raise CalibrationError(
            f"cameras {missing} never saw the board in the same frame as camera {names[0]!r} or a camera linked to it; "
            "record frames where neighbouring cameras see the board together"
        )
    return [known[j] for j in range(n)]


def _check_distinct_cameras(usable: Sequence[Mapping[int, Detection]], names: Sequence[str]) -> None:
    """Refuses two cameras whose every shared view has the same corners: the same images given
    twice (a stereo baseline of 0 would follow, and every triangulation would fail)."""
    for a in range(len(usable)):
        for b in range(a + 1, len(usable)):
            shared = sorted(set(usable[a]) & set(usable[b]))
            if shared and all(
                np.array_equal(usable[a][f][0], usable[b][f][0]) and np.allclose(usable[a][f][1], usable[b][f][1], atol=1e-6)
                for f in shared
            ):
                raise CalibrationError(
                    f"cameras {names[a]!r} and {names[b]!r} see identical images in all {len(shared)} shared views; "
                    "give each camera its own images (the same folder or video twice?)"
                )


#: Largest RMS distance (pixels) of a view's corners from the homography of the board's plane
#: fitted to them; corners assigned to the wrong board points (a wrong --board-size) lie far off.
_MAX_HOMOGRAPHY_RMS_PX = 3.0


def _check_detections_fit_the_board(
    usable: Sequence[Mapping[int, Detection]], names: Sequence[str], object_points: np.ndarray
) -> None:
    """Refuses views whose corners do not lie on a projective image of the board's grid (the
    board's points are planar, so the true corners are a homography of them up to lens
    distortion)."""
    import cv2

    for c, views in enumerate(usable):
        bad = []
        for frame, (ids, pixels) in views.items():
            board_xy = object_points[ids, :2].astype(np.float64)
            homography, _ = cv2.findHomography(board_xy, pixels, 0)
            if homography is None:
                bad.append(frame)
                continue
            mapped = cv2.perspectiveTransform(board_xy[None], homography)[0]
            if float(np.sqrt(np.mean(np.sum((mapped - pixels) ** 2, axis=1)))) > _MAX_HOMOGRAPHY_RMS_PX:
                bad.append(frame)
        if len(bad) > len(views) // 2:
            raise CalibrationError(
                f"camera {names[c]!r}: in {len(bad)} of {len(views)} views the corners do not lie on a grid of the given "
                f"board (frames {sorted(bad)[:10]}); check --board-size (inner corners for a chessboard, squares for ChArUco)"
            )


def calibrate_cameras(
    detections: Sequence[Mapping[int, Detection]],
    board: Board,
    image_sizes_px: Sequence[tuple[int, int]],
    *,
    names: Optional[Sequence[str]] = None,
    min_corners: int = 6,
    f_scale_px: float = 2.0,
    max_nfev: int = 200,
    fix_k3: bool = False,
) -> CalibrationResult:
    """Intrinsics and extrinsics of every camera from board detections (see the module doc).

    Args:
        detections: per camera, ``{frame_index: (ids (P,), pixels (P, 2))}``; the same frame index
            in two cameras means the same board pose.
        board: the :class:`~armo.calibration.boards.Chessboard` or ``CharucoBoard``.
        image_sizes_px: per camera, (width, height).
        names: camera names (default cam_0, cam_1, ...).
        min_corners: views with fewer corners are ignored.
        f_scale_px: the Huber loss's scale, pixels (residuals beyond it count linearly).
        max_nfev: the bundle adjustment's evaluation budget.
        fix_k3: hold the sixth-order radial coefficient k3 at 0 (few views, or boards that do
            not reach the image corners, leave it poorly determined and it trades off with k1, k2
            and the focal length).

    Raises:
        CalibrationError: a camera with fewer than 3 usable views, cameras not linked by shared
            views, two cameras whose detections are identical (the same images twice), or
            detections that do not fit the board (a board size other than the board's).
    """
    import cv2
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    n_cameras = len(detections)
    names = list(names) if names is not None else [f"cam_{i}" for i in range(n_cameras)]
    if len(names) != n_cameras or len(image_sizes_px) != n_cameras:
        raise CalibrationError(f"{n_cameras} cameras of detections, {len(names)} names, {len(image_sizes_px)} image sizes")
    object_points = board.object_points_m()
    usable: list[dict[int, Detection]] = []
    for c, per_camera in enumerate(detections):
        views = {}
        for frame, (ids, pixels) in per_camera.items():
            ids = np.asarray(ids, dtype=np.int64).reshape(-1)
            pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
            keep = np.all(np.isfinite(pixels), axis=1) & (ids >= 0) & (ids < len(object_points))
            if keep.sum() >= min_corners:
                views[int(frame)] = (ids[keep], pixels[keep])
        if len(views) < 3:
            raise CalibrationError(f"camera {names[c]!r}: {len(views)} views with ≥ {min_corners} corners; at least 3 are needed")
        usable.append(views)
    _check_distinct_cameras(usable, names)
    _check_detections_fit_the_board(usable, names, object_points)

    # 1. intrinsics and per-view board poses
    intrinsics = np.zeros((n_cameras, _N_INTRINSICS))
    poses: list[dict[int, np.ndarray]] = []
    initial_rms: dict[str, float] = {}
    for c, views in enumerate(usable):
        frames = sorted(views)
        objects = [object_points[views[f][0]].astype(np.float32) for f in frames]
        images = [views[f][1].astype(np.float32) for f in frames]
        flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
        rms, matrix, distortion, rvecs, tvecs = cv2.calibrateCamera(objects, images, tuple(image_sizes_px[c]), None, None, flags=flags)
        distortion = np.asarray(distortion).reshape(-1)
        intrinsics[c] = [matrix[0, 0], matrix[1, 1], matrix[0, 2], matrix[1, 2], *distortion[:5]]
        poses.append({f: _transform(r, t) for f, r, t in zip(frames, rvecs, tvecs)})
        initial_rms[names[c]] = float(rms)

    # 2-3. extrinsics and board poses
    camera_from_world = _initial_extrinsics(names, poses)
    frames = sorted(set().union(*[set(v) for v in usable]))
    frame_index = {f: i for i, f in enumerate(frames)}
    world_from_board = []
    for f in frames:
        c = max((c for c in range(n_cameras) if f in poses[c]), key=lambda c: len(usable[c][f][0]))
        world_from_board.append(np.linalg.inv(camera_from_world[c]) @ poses[c][f])

    # observations, flattened
    obs_camera, obs_frame, obs_point, obs_pixels = [], [], [], []
    for c, views in enumerate(usable):
        for f, (ids, pixels) in views.items():
            obs_camera.append(np.full(len(ids), c))
            obs_frame.append(np.full(len(ids), frame_index[f]))
            obs_point.append(ids)
            obs_pixels.append(pixels)
    cam_idx, frame_idx = np.concatenate(obs_camera), np.concatenate(obs_frame)
    points_board = object_points[np.concatenate(obs_point)]
    pixels_observed = np.concatenate(obs_pixels)
    n_obs, n_frames = len(cam_idx), len(frames)

    # 4. bundle adjustment: x = [intrinsics (C, 9) | cameras 1.. (C-1, 6) | boards (F, 6)]
    off_extrinsics = n_cameras * _N_INTRINSICS
    off_boards = off_extrinsics + (n_cameras - 1) * 6

    def pack() -> np.ndarray:
        cams = [np.concatenate([_rotvec(t), t[:3, 3]]) for t in camera_from_world[1:]]
        boards = [np.concatenate([_rotvec(t), t[:3, 3]]) for t in world_from_board]
        return np.concatenate([intrinsics.reshape(-1), np.concatenate(cams) if cams else np.zeros(0), np.concatenate(boards)])

    def residuals(x: np.ndarray) -> np.ndarray:
        k = x[:off_extrinsics].reshape(n_cameras, _N_INTRINSICS)
        if fix_k3:
            k = k.copy()
            k[:, 8] = 0.0
        cams = np.concatenate([np.zeros((1, 6)), x[off_extrinsics:off_boards].reshape(n_cameras - 1, 6)])
        boards = x[off_boards:].reshape(n_frames, 6)
        r_board, r_cam = _rodrigues(boards[:, :3]), _rodrigues(cams[:, :3])
        world = np.einsum("nij,nj->ni", r_board[frame_idx], points_board) + boards[frame_idx, 3:]
        in_camera = np.einsum("nij,nj->ni", r_cam[cam_idx], world) + cams[cam_idx, 3:]
        return (_project(k[cam_idx], in_camera) - pixels_observed).reshape(-1)

    sparsity = lil_matrix((2 * n_obs, off_boards + 6 * n_frames), dtype=np.int8)
    rows = np.arange(n_obs)
    for u in (0, 1):
        for j in range(_N_INTRINSICS - 1 if fix_k3 else _N_INTRINSICS):  # k3 is the last; held, it moves nothing
            sparsity[2 * rows + u, cam_idx * _N_INTRINSICS + j] = 1
        moving = cam_idx > 0
        for j in range(6):
            sparsity[2 * rows[moving] + u, off_extrinsics + (cam_idx[moving] - 1) * 6 + j] = 1
            sparsity[2 * rows + u, off_boards + frame_idx * 6 + j] = 1
    solution = least_squares(
        residuals, pack(), jac_sparsity=sparsity, loss="huber", f_scale=f_scale_px, x_scale="jac", method="trf", max_nfev=max_nfev
    )
    x = solution.x
    k = x[:off_extrinsics].reshape(n_cameras, _N_INTRINSICS)
    if fix_k3:
        k[:, 8] = 0.0
    cams = np.concatenate([np.zeros((1, 6)), x[off_extrinsics:off_boards].reshape(n_cameras - 1, 6)])
    boards = x[off_boards:].reshape(n_frames, 6)
    errors = np.linalg.norm(residuals(x).reshape(-1, 2), axis=1)

    cameras = []
    for c in range(n_cameras):
        fx, fy, cx, cy = k[c, :4]
        cameras.append(
            Camera(names[c], tuple(image_sizes_px[c]), [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], k[c, 4:], cams[c, :3], cams[c, 3:])
        )
    rms = {names[c]: float(np.sqrt(np.mean(errors[cam_idx == c] ** 2))) for c in range(n_cameras)}
    group = CameraGroup(
        cameras,
        metadata={"source_format": "armo_calibrate", "source_unit": "m", "reprojection_error_px": float(np.sqrt(np.mean(errors**2)))},
    )
    return CalibrationResult(
        cameras=group,
        rms_px=rms,
        median_px={names[c]: float(np.median(errors[cam_idx == c])) for c in range(n_cameras)},
        n_views={names[c]: len(usable[c]) for c in range(n_cameras)},
        n_corners={names[c]: int((cam_idx == c).sum()) for c in range(n_cameras)},
        world_from_board={f: _transform(boards[i, :3], boards[i, 3:]) for f, i in frame_index.items()},
        initial_rms_px=initial_rms,
    )


def _frame_number(path: Path) -> Optional[int]:
    numbers = re.findall(r"\d+", path.stem)
    return int(numbers[-1]) if numbers else None


def read_frames(source: Union[str, Path], *, every_nth: int = 1) -> Iterator[tuple[int, np.ndarray]]:
    """``(frame_index, image)`` of a folder of images, a glob pattern or a video.

    Images are matched across cameras by the last number in their file name (``left07.jpg`` → 7)
    when every file has a distinct one, else by their position in name order; a video's frames by
    their position.
    """
    import cv2

    text = str(source)
    path = Path(text)
    if any(ch in text for ch in "*?["):
        files = sorted(Path(p) for p in glob.glob(text))
        if not files:
            raise CalibrationFileNotFoundError(f"no images match {text!r}")
    elif path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)
        if not files:
            raise CalibrationFileNotFoundError(f"folder {text!r} holds no images ({', '.join(sorted(_IMAGE_SUFFIXES))})")
    elif path.is_file():
        capture = cv2.VideoCapture(text)
        if not capture.isOpened():
            raise CalibrationFileNotFoundError(f"{text!r} is not a video OpenCV can open")
        index = 0
        try:
            while True:
                ok, image = capture.read()
                if not ok:
                    break
                if index % every_nth == 0:
                    yield index, image
                index += 1
        finally:
            capture.release()
        return
    else:
        raise CalibrationFileNotFoundError(f"{text!r} is neither a folder of images, a glob pattern nor a video")
    numbers = [_frame_number(p) for p in files]
    if None in numbers or len(set(numbers)) != len(numbers):
        numbers = list(range(len(files)))
    for number, file in zip(numbers, files):
        if number % every_nth:
            continue
        image = cv2.imread(str(file))
        if image is None:
            raise CalibrationFileNotFoundError(f"{file}: not an image OpenCV can read")
        yield int(number), image


def detect_boards(
    sources: Sequence[Union[str, Path]], board: Board, *, every_nth: int = 1
) -> tuple[list[dict[int, Detection]], list[tuple[int, int]]]:
    """Board detections and image sizes per camera, from one source (see :func:`read_frames`) each."""
    detections, sizes = [], []
    for source in sources:
        found: dict[int, Detection] = {}
        size: Optional[tuple[int, int]] = None
        for frame, image in read_frames(source, every_nth=every_nth):
            size = (int(image.shape[1]), int(image.shape[0]))
            detection = board.detect(image)
            if detection is not None:
                found[frame] = detection
        if size is None:
            raise CalibrationFileNotFoundError(f"{source!s}: no frames")
        detections.append(found)
        sizes.append(size)
    return detections, sizes


def run_calibrate(args: "argparse.Namespace") -> int:
    """``armo-fit calibrate``: detect, calibrate, print the per-camera table, write the TOML."""
    from armo.calibration.anipose_toml import write_anipose_toml
    from armo.calibration.boards import CharucoBoard, Chessboard

    names, sources = [], []
    for item in args.camera:
        if "=" not in item:
            raise ValueError(f"--camera takes NAME=SOURCE, got {item!r}")
        name, source = item.split("=", 1)
        names.append(name)
        sources.append(source)
    if len(names) < 1 or len(set(names)) != len(names):
        raise ValueError(f"--camera names must be distinct, got {names}")
    try:
        columns, rows = (int(v) for v in args.board_size.lower().split("x"))
    except ValueError:
        raise ValueError(f"--board-size takes COLSxROWS such as 9x6, got {args.board_size!r}") from None
    if args.every < 1:
        raise ValueError(f"--every must be at least 1, got {args.every}")
    if args.board == "chessboard":
        board: Board = Chessboard((columns, rows), args.square_mm / 1000)
    else:
        if args.marker_mm is None:
            raise ValueError("--marker-mm is needed for a ChArUco board")
        board = CharucoBoard((columns, rows), args.square_mm / 1000, args.marker_mm / 1000, args.dictionary)
    detections, sizes = detect_boards(sources, board, every_nth=args.every)
    for name, found in zip(names, detections):
        print(f"{name}: board found in {len(found)} frames")
        if not found:
            raise CalibrationError(
                f"camera {name!r}: the {args.board} {args.board_size} was found in no frame; check --board-size "
                "(inner corners COLSxROWS for a chessboard, e.g. 9x6 for a board of 10x7 squares; squares for ChArUco)"
            )
    result = calibrate_cameras(detections, board, sizes, names=names, fix_k3=args.fix_k3)
    print(result.table())
    write_anipose_toml(result.cameras, args.output)
    print(f"wrote {args.output}")
    return 0
