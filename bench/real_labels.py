"""The fit on real hand labels: DANNCE / Label3D's freely moving mouse (issue 8 §4).

``../shared/data/dannce_mouse/label3d_dannce.mat``: six calibrated cameras and 91 frames of 22
hand-labelled points (2D in every camera, and their 3D positions; see that folder's README).
The labels' 2D points are exact reprojections of the 3D labels, one-based (MATLAB) pixels.

- **Leave one camera out**: for each camera, fit the model to the other five cameras' labels
  and predict the left-out camera's labels by projecting the fitted keypoints; the reference
  is triangulating the same five cameras' labels and projecting that. Reprojection error in the
  left-out camera (median, mean, 90th percentile, pixels) and 3D error against the 3D labels
  (mm), per point and overall, tail points apart.
- Each case runs on the labels as they are and with Gaussian noise added to the 2D labels
  (``--noise-px``, default 0 and 2 px): DANNCE's 2D labels are exact reprojections of its 3D
  labels, so triangulating them is exact and only noisy labels compare the fit with a
  triangulation that has errors of its own, as a detector's would.
- **Sparse view**: three cameras, 30 % of the 2D labels dropped at random (seeded): the fit
  against triangulation of what is left, on the points triangulation reaches, and how many
  points each fills.

The 22 DANNCE points go onto the model through ``KEYPOINT_MAP`` (below): existing keypoints
where the names agree, new keypoints at joints elsewhere (spine, limbs). The frames are not
contiguous, so the temporal term is off; there are no clouds. Fit options: the defaults
(``--fast`` for smaller iteration caps while developing): the mapped set is a lab's, so its
keypoints are placed from the data (``--options '{"place_keypoints": false}'`` holds them).

    python bench/real_labels.py [--data ../shared/data] [--fast] [--options JSON] [--json bench/results/real_labels.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

#: DANNCE's mouse22 point → the model's keypoint (a name) or a new keypoint at a joint.
KEYPOINT_MAP = {
    "EarL": "left_ear",
    "EarR": "right_ear",
    "Snout": "nose",
    "SpineF": {"joint": "spine_thoracic"},
    "SpineM": {"joint": "spine_lumbar"},
    "Tail(base)": "tail_base",
    "Tail(mid)": {"joint": "tail_4"},
    "Tail(end)": "tail_tip",
    "ForepawL": "left_forepaw",
    "WristL": {"joint": "wrist_l"},
    "ElbowL": {"joint": "elbow_l"},
    "ShoulderL": {"joint": "shoulder_l"},
    "ForepawR": "right_forepaw",
    "WristR": {"joint": "wrist_r"},
    "ElbowR": {"joint": "elbow_r"},
    "ShoulderR": {"joint": "shoulder_r"},
    "HindpawL": "left_hindpaw",
    "AnkleL": "left_ankle",
    "KneeL": {"joint": "knee_l"},
    "HindpawR": "right_hindpaw",
    "AnkleR": "right_ankle",
    "KneeR": {"joint": "knee_r"},
}
TAIL_POINTS = ("Tail(mid)", "Tail(end)")
#: The DANNCE demo's cameras record 1320×1048 (the file stores no image size).
IMAGE_SIZE_PX = (1320, 1048)


#: The real test data (``$ARMO_TEST_DATA``, else ``../shared/data`` beside the project).
DEFAULT_DATA = Path(os.environ.get("ARMO_TEST_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data"))


def dannce_folder(data: Path) -> Path:
    """The DANNCE labels' folder under ``data``; exits saying where it looked when it is absent."""
    folder = data / "dannce_mouse"
    if not folder.is_dir():
        raise SystemExit(f"no DANNCE labels at {folder} (set --data or ARMO_TEST_DATA)")
    return folder


def load_labels(folder: Path):
    """Cameras (metres, zero-based pixels) and the labels (:class:`armo.keypoint_files.label3d.Label3DLabels`)."""
    import armo
    from armo.keypoint_files.label3d import read_label3d_labels

    cameras = armo.CameraGroup.load(folder / "label3d_dannce.mat", image_size_px=IMAGE_SIZE_PX)
    labels = read_label3d_labels(folder / "label3d_dannce.mat", skeleton=folder / "mouse22_skeleton.mat")
    return cameras, list(labels.names), labels.points_2d, labels.points_3d_m, labels.frame_indices


def model_and_map(names, model_path=None, rig=None):
    import armo
    from armo.keypoint_files import KeypointMap, KeypointTarget

    targets = {}
    for name in names:
        target = KEYPOINT_MAP[name]
        if isinstance(target, str):
            targets[name] = KeypointTarget(target)
        else:
            targets[name] = KeypointTarget(f"dannce_{name}", joint=target["joint"])
    model = armo.BodyModel.builtin(rig) if rig else armo.BodyModel.load(model_path)
    return model, KeypointMap(targets, source="bench/real_labels.py KEYPOINT_MAP")


def on_model(model, keymap, names, labels_2d, frames):
    """(T, C, K, 3) on the model (with its new keypoints) and, per DANNCE point, its keypoint."""
    from armo.keypoint_files import KeypointTable, camera_keypoints

    tables = [KeypointTable(labels_2d[:, c], tuple(names), frames, source=f"camera {c}") for c in range(labels_2d.shape[1])]
    data = camera_keypoints(tables, model, keymap)
    index = [list(data.model.keypoint_names).index(keymap.keypoints[n].name) for n in names]
    return data.model, data.keypoints, np.asarray(index)


def fit_keypoints(model, cameras, keypoints, options):
    """Fitted keypoints (T, K, 3), metres, world frame, and the fit's seconds."""
    import armo

    start = time.perf_counter()
    result = armo.fit(model, cameras, keypoints=keypoints, options=options)
    return result.keypoints, time.perf_counter() - start, result


def errors_px(cameras_one, points_m, labels_2d_one):
    """Pixel distance (T, P) of projected points to one camera's labels; NaN where either is missing."""
    projected = cameras_one.project(points_m)[0]
    return np.linalg.norm(projected - labels_2d_one[..., :2], axis=-1)


def summary(values) -> dict:
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return {"n": 0}
    return {"n": int(values.size), "median": float(np.median(values)), "mean": float(values.mean()),
            "p90": float(np.percentile(values, 90)), "max": float(values.max())}


def leave_one_camera_out(cameras, names, model, keymap, labels_2d, points_3d, frames, options):
    import warnings

    import armo
    from armo.report.fit_warnings import bone_scale_warnings

    warnings.simplefilter("ignore", armo.errors.FitConvergenceWarning)  # counted in the table instead

    body = np.array([n not in TAIL_POINTS for n in names])
    rows = []
    fit_px, tri_px, fit_mm, tri_mm = [], [], [], []
    per_point_fit_mm, per_point_tri_mm = [], []
    for held in range(len(cameras)):
        kept = [c for c in range(len(cameras)) if c != held]
        group = armo.CameraGroup([cameras[c] for c in kept])
        fitted_model, keypoints, index = on_model(model, keymap, names, labels_2d[:, kept], frames)
        fitted, seconds, result = fit_keypoints(fitted_model, group, keypoints, options)
        fitted_points = fitted[:, index]
        triangulated = group.triangulate(labels_2d[:, kept], n_threads=options.n_threads)
        held_group = armo.CameraGroup([cameras[held]])
        e_fit = errors_px(held_group, fitted_points, labels_2d[:, held])
        e_tri = errors_px(held_group, triangulated, labels_2d[:, held])
        d_fit = np.linalg.norm(fitted_points - points_3d, axis=-1) * 1000.0
        d_tri = np.linalg.norm(triangulated - points_3d, axis=-1) * 1000.0
        fit_px.append(e_fit[:, body]), tri_px.append(e_tri[:, body]), fit_mm.append(d_fit[:, body]), tri_mm.append(d_tri[:, body])
        per_point_fit_mm.append(d_fit), per_point_tri_mm.append(d_tri)
        rows.append({
            "held_out": cameras[held].name, "fit_seconds": seconds,
            "fit_px": summary(e_fit[:, body]), "triangulation_px": summary(e_tri[:, body]),
            "fit_mm": summary(d_fit[:, body]), "triangulation_mm": summary(d_tri[:, body]),
            "scale": float(result.params.scale),
            "bone_scale_groups_at_bounds": len(bone_scale_warnings(fitted_model, result.params.bone_scales, shape_frame_numbers=frames)),
            "phases_at_cap": sum(not c.converged for c in result.convergence),
            # Where the shape stage placed the lab's keypoints, mm from their definitions (DANNCE names).
            "placement_mm": {n: float(1000 * np.linalg.norm(result.keypoint_offsets[i])) for n, i in zip(names, index)},
        })
        print(f"  held out {cameras[held].name}: fit {rows[-1]['fit_px']['median']:.2f} / {rows[-1]['fit_px']['mean']:.2f} px, "
              f"triangulation {rows[-1]['triangulation_px']['median']:.2f} / {rows[-1]['triangulation_px']['mean']:.2f} px "
              f"(median / mean, body points); 3D {rows[-1]['fit_mm']['mean']:.2f} vs {rows[-1]['triangulation_mm']['mean']:.2f} mm; "
              f"{seconds:.1f} s; σ {rows[-1]['scale']:.3f}, {rows[-1]['bone_scale_groups_at_bounds']} bone-scale groups at their bounds, "
              f"{rows[-1]['phases_at_cap']} phases at their cap; keypoints placed up to "
              f"{max(rows[-1]['placement_mm'].values()):.1f} mm from their definitions", flush=True)
    fit_all, tri_all = np.stack(per_point_fit_mm), np.stack(per_point_tri_mm)
    return {
        "per_camera": rows,
        "body_points": {"fit_px": summary(np.concatenate(fit_px)), "triangulation_px": summary(np.concatenate(tri_px)),
                        "fit_mm": summary(np.concatenate(fit_mm)), "triangulation_mm": summary(np.concatenate(tri_mm)),
                        "fit_over_10mm": int(np.sum(np.concatenate(fit_mm) > 10)),
                        "triangulation_over_10mm": int(np.sum(np.concatenate(tri_mm) > 10))},
        "per_point_mm": {n: {"fit": summary(fit_all[:, :, p]), "triangulation": summary(tri_all[:, :, p])} for p, n in enumerate(names)},
    }


def sparse_view(cameras, names, model, keymap, labels_2d, points_3d, frames, options, seed=0):
    import armo

    rng = np.random.default_rng(seed)
    kept = [0, 2, 4]
    sparse = labels_2d[:, kept].copy()
    drop = rng.random(sparse.shape[:3]) < 0.3
    sparse[drop] = (np.nan, np.nan, 0.0)
    group = armo.CameraGroup([cameras[c] for c in kept])
    fitted_model, keypoints, index = on_model(model, keymap, names, sparse, frames)
    fitted, seconds, _ = fit_keypoints(fitted_model, group, keypoints, options)
    fitted_points = fitted[:, index]
    triangulated = group.triangulate(sparse, n_threads=options.n_threads)
    labelled = np.isfinite(points_3d).all(axis=-1)
    reached = np.isfinite(triangulated).all(axis=-1) & labelled
    d_fit = np.linalg.norm(fitted_points - points_3d, axis=-1) * 1000.0
    d_tri = np.linalg.norm(triangulated - points_3d, axis=-1) * 1000.0
    body = np.array([n not in TAIL_POINTS for n in names])[None, :]
    out = {
        "cameras": [cameras[c].name for c in kept], "dropped_fraction": float(drop.mean()), "fit_seconds": seconds,
        "labelled_points": int(labelled.sum()), "triangulation_reaches": int(reached.sum()),
        "fit_fills": int((np.isfinite(fitted_points).all(axis=-1) & labelled).sum()),
        "on_points_triangulation_reaches": {"fit_mm": summary(d_fit[reached & body]), "triangulation_mm": summary(d_tri[reached & body])},
        "on_points_triangulation_misses": {"fit_mm": summary(d_fit[~reached & labelled & body])},
    }
    print(f"  sparse view ({out['cameras']}, {out['dropped_fraction']:.0%} dropped): triangulation reaches "
          f"{out['triangulation_reaches']} of {out['labelled_points']} points, the fit fills {out['fit_fills']}; on the reached "
          f"body points 3D {out['on_points_triangulation_reaches']['fit_mm']['mean']:.2f} (fit) vs "
          f"{out['on_points_triangulation_reaches']['triangulation_mm']['mean']:.2f} mm (triangulation), mean", flush=True)
    return out


def main() -> None:
    import sys

    import armo

    sys.path.insert(0, str(Path(__file__).parent))
    from fit_accuracy import machine  # the machine as the other benchmarks record it (lscpu)

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--fast", action="store_true", help="small iteration caps (development)")
    parser.add_argument("--options", type=json.loads, default={},
                        help='FitOptions settings as JSON, e.g. \'{"shape_robust_scales_px": [80, 40]}\'')
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--model", type=Path, default=None, help="a body model file (default: the default mouse)")
    parser.add_argument("--rig", choices=["head_fixed", "freely_moving"], default=None,
                        help="a built-in rig of the default mouse instead of --model")
    parser.add_argument("--noise-px", type=float, nargs="+", default=[0.0, 2.0],
                        help="Gaussian noise added to the 2D labels (the labels are exact reprojections of the 3D ones)")
    parser.add_argument("--json", type=Path, default=Path(__file__).parent / "results" / "real_labels.json")
    args = parser.parse_args()
    cameras, names, labels_2d, points_3d, frames = load_labels(dannce_folder(args.data))
    model, keymap = model_and_map(names, args.model, args.rig)
    options = armo.FitOptions(temporal_weight=0.0, n_threads=args.threads)
    if args.fast:
        options = options.replace(shape_iterations=(40, 60), pose_iterations=(10, 40))
    if args.options:
        options = options.replace(**{k: tuple(v) if isinstance(v, list) else v for k, v in args.options.items()})
    print(f"{len(frames)} frames, {len(cameras)} cameras, {len(names)} points; options: {'fast' if args.fast else 'defaults'} "
          f"{args.options or ''}, "
          f"temporal weight 0, {args.threads} threads", flush=True)
    runs = {}
    for noise_px in args.noise_px:
        noisy = labels_2d.copy()
        if noise_px > 0:
            noisy[..., :2] += np.random.default_rng(1).normal(0.0, noise_px, noisy[..., :2].shape)
        print(f"2D labels with {noise_px:g} px Gaussian noise per coordinate:", flush=True)
        loco = leave_one_camera_out(cameras, names, model, keymap, noisy, points_3d, frames, options)
        b = loco["body_points"]
        print(f"leave one camera out, body points: fit {b['fit_px']['median']:.2f} / {b['fit_px']['mean']:.2f} px, triangulation "
              f"{b['triangulation_px']['median']:.2f} / {b['triangulation_px']['mean']:.2f} px (median / mean); 3D mean "
              f"{b['fit_mm']['mean']:.2f} vs {b['triangulation_mm']['mean']:.2f} mm; over 10 mm: {b['fit_over_10mm']} vs "
              f"{b['triangulation_over_10mm']} of {b['fit_mm']['n']}", flush=True)
        sparse = sparse_view(cameras, names, model, keymap, noisy, points_3d, frames, options)
        runs[f"{noise_px:g}px"] = {"leave_one_camera_out": loco, "sparse_view": sparse}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({
        "machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "options": "fast" if args.fast else "defaults", "option_changes": args.options, "runs": runs,
    }, indent=1))


if __name__ == "__main__":
    main()
