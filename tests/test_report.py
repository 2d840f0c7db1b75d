"""The report (armo.report): its numbers against direct computations, its warnings, figures
that print legibly, a self-contained page, and the `report` command."""

from __future__ import annotations

import argparse
import base64
import dataclasses
import io
import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import numpy as np
import pytest

import armo
from armo.report import build_figures, collect_report_data, report
from armo.report import cli as report_cli
from armo.report.fit_warnings import describe_frames, loss_outlier_warnings, rotation_bound_warnings, bone_scale_warnings
from armo.report.inputs import read_behaviour_csv
from armo.report.statistics import cloud_to_mesh_distances_m
from armo.results import ArrayObservations, ResultsStoreError, fit_to_store
from armo.results.results import Results

N_FRAMES = 20
FPS = 60.0
#: Pose caps so small that every batch runs into them (the early stop needs 20 iterations).
CAPPED = armo.FitOptions(shape_frames=10, shape_iterations=(20, 20), pose_iterations=(2, 3), batch_size=15, n_threads=1)


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def session(model: armo.BodyModel):
    from armo.synth import make_session

    return make_session(n_frames=N_FRAMES, seed=1, model=model)


def _results(model, session, options: armo.FitOptions) -> Results:
    fit = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=options)
    return Results.from_fit(fit, session.cameras, fps=FPS, keypoints_2d=session.keypoints, options=dataclasses.asdict(options))


@pytest.fixture(scope="module")
def results(model, session) -> Results:
    """A tiny real fit with the 2D inputs, whose pose phases all ran to their caps."""
    return _results(model, session, CAPPED)


@pytest.fixture(scope="module")
def without_clouds(model, session) -> Results:
    """The same fit without the point-cloud term (the comparison of the paper's Fig. 5)."""
    return _results(model, session, CAPPED.replace(point_cloud_weight=0.0))


BEHAVIOUR = np.array([0] * 8 + [1] * 6 + [0] * 6)


@pytest.fixture(scope="module")
def data(results, session):
    return collect_report_data(results, clouds=session.points, behaviour=BEHAVIOUR, behaviour_names=["walk", "rear"], n_threads=1)


@pytest.fixture(scope="module")
def stored(model, session, tmp_path_factory):
    """Results stores of recording frames 1000..1019, with and without the point-cloud term,
    their cloud file and a behaviour CSV."""
    from armo.point_clouds.cloud_file import write_clouds

    folder = tmp_path_factory.mktemp("stored")
    frames = np.arange(N_FRAMES) + 1000
    cameras = armo.CameraGroup.from_dict(session.cameras.to_dict())
    for name, options in (("results.h5", CAPPED), ("without_clouds.h5", CAPPED.replace(point_cloud_weight=0.0))):
        fit_to_store(model, cameras, ArrayObservations(session.keypoints, session.points), folder / name,
                     options=options, frame_indices=frames, fps=FPS, max_workers=1)
    write_clouds(folder / "clouds.h5", session.points, frames)
    rows = ["frame,behaviour"] + [f"{f},{'groom' if f < 1010 else 'walk'}" for f in frames[::2]]
    (folder / "behaviour.csv").write_text("\n".join(rows) + "\n")
    return folder


@pytest.fixture(scope="module")
def drawn(stored):
    """`armo-fit report` on the stored fit with the comparison fit, the clouds and behaviour, in
    PNG and SVG: its exit status and output, what report() returned, and the figures it drew
    (kept by wrapping report and build_figures, so the figures are checked as saved)."""
    import contextlib

    import armo.report

    files, specs, out = [], [], io.StringIO()
    with pytest.MonkeyPatch.context() as patch, contextlib.redirect_stdout(out):
        patch.setattr(armo.report, "build_figures", lambda data: specs.extend(build_figures(data)) or specs)
        patch.setattr(armo.report, "report", lambda *a, **k: files.append(report(*a, **k)) or files[0])
        code = report_cli.main([
            str(stored / "results.h5"), "--output", str(stored / "report"), "--compare", str(stored / "without_clouds.h5"),
            "--clouds", str(stored / "clouds.h5"), "--behaviour", str(stored / "behaviour.csv"), "--format", "png,svg",
            "--max-frames", "12", "--threads", "1",
        ])
    return code, out.getvalue(), (files or [None])[0], specs


@pytest.fixture(scope="module")
def written(drawn):
    """The ReportFiles of the command's report."""
    return drawn[2]


# ----------------------------------------------------------------------------- statistics
def test_pca_variance_sums_to_one_and_all_components_rebuild_the_postures(model, results, data) -> None:
    pca = data.pca
    assert "tail" not in " ".join(pca.joint_names) and pca.joint_names[0] == model.joint_names[0]
    assert np.isclose(pca.explained_variance_ratio.sum(), 1.0, atol=1e-12)
    assert np.all(np.diff(pca.explained_variance_ratio) <= 1e-15) and pca.explained_variance_ratio[0] > 0.1
    components = pca.components.reshape(len(pca.components), -1)
    assert np.allclose(components @ components.T, np.eye(len(components)), atol=1e-10)
    # The root frame, independently: the same pose with θ_root = 0 and γ = 0 has these joints.
    params = results.params(data.series_positions)
    rotvecs = params.rotvecs.copy()
    rotvecs[:, 0] = 0.0
    unrooted = dataclasses.replace(params, rotvecs=rotvecs, translations=np.zeros_like(params.translations))
    expected = model.pose(unrooted, vertices=False, keypoints=False).joints[:, pca.joint_indices]
    assert np.allclose(pca.reconstruct(pca.scores_m), expected, atol=1e-9)
    assert np.allclose(pca.mean_m, expected.mean(axis=0), atol=1e-12)
    assert np.allclose(pca.scores_m.var(axis=0, ddof=1), pca.explained_variance_m2, rtol=1e-8, atol=1e-16)
    assert pca.n_components_for(1.0) <= len(components) and pca.n_components_for(0.5) >= 1


def test_reprojection_errors_equal_a_direct_projection(results, data, session) -> None:
    errors = data.keypoints.reprojection_errors_px
    keypoints_2d = session.keypoints[data.keypoints.frame_positions]
    keypoints_m = results.keypoints(data.keypoints.frame_positions)
    detected = (keypoints_2d[..., 2] > 0) & np.isfinite(keypoints_2d[..., :2]).all(-1)
    assert (~detected).any() and detected.any()  # the synthetic session has missing views
    for c, camera in enumerate(results.cameras):
        direct = np.linalg.norm(camera.project(keypoints_m) - keypoints_2d[:, c, :, :2], axis=-1)
        assert np.allclose(errors[:, c][detected[:, c]], direct[detected[:, c]], rtol=1e-12, atol=1e-9)
        assert np.isnan(errors[:, c][~detected[:, c]]).all()
    assert 0.5 < np.nanmedian(errors) < 30.0  # a real, imperfect fit


def test_triangulation_distances_equal_a_direct_triangulation(results, data) -> None:
    positions = data.keypoints.frame_positions
    triangulated = results.cameras.triangulate(results.keypoints_2d(positions), threshold_px=CAPPED.triangulation_threshold_px)
    direct = np.linalg.norm(triangulated - results.keypoints(positions), axis=-1)
    assert np.array_equal(np.isnan(direct), np.isnan(data.keypoints.triangulation_distances_m))
    assert np.allclose(data.keypoints.triangulation_distances_m, direct, equal_nan=True, atol=1e-12)
    assert np.nanmedian(direct) < 0.02


def _brute_force_distances(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact point-to-mesh distances: the closest point of every triangle by its Voronoi regions
    (Ericson, Real-Time Collision Detection, 5.1.5), the minimum over all triangles."""
    a, b, c = (vertices[faces[:, i]][None] for i in range(3))  # (1, F, 3)
    p = points[:, None]  # (P, 1, 3)
    ab, ac, ap, bp, cp = b - a, c - a, p - a, p - b, p - c

    def dot(x, y):
        return np.sum(x * y, axis=-1)

    d1, d2, d3, d4, d5, d6 = dot(ab, ap), dot(ac, ap), dot(ab, bp), dot(ac, bp), dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        on_ab = a + (d1 / (d1 - d3))[..., None] * ab
        on_ac = a + (d2 / (d2 - d6))[..., None] * ac
        on_bc = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[..., None] * (c - b)
        total = va + vb + vc
        inside = a + (vb / total)[..., None] * ab + (vc / total)[..., None] * ac
    regions = [
        (d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (d6 >= 0) & (d5 <= d6), (vb <= 0) & (d2 >= 0) & (d6 <= 0), (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
    ]
    shape = np.broadcast_shapes(d1.shape + (3,), a.shape)
    candidates = [np.broadcast_to(x, shape) for x in (a, b, on_ab, c, on_ac, on_bc)]
    closest = np.select([r[..., None] for r in regions], candidates, default=inside)
    return np.linalg.norm(closest - p, axis=-1).min(axis=1)


def test_cloud_distances_equal_a_brute_force_reference(results, session, rng) -> None:
    vertices = results.vertices([3])
    cloud = session.points[3]
    points = np.concatenate([
        cloud[rng.choice(len(cloud), 40, replace=False)],  # near the surface, either side
        vertices[0, rng.choice(results.model.n_vertices, 5, replace=False)],  # on vertices: 0
        vertices[0].mean(axis=0) + rng.normal(0.0, 0.05, (10, 3)),  # far and inside
    ])
    got = cloud_to_mesh_distances_m([points], vertices, results.model.faces)[0]
    want = _brute_force_distances(points, vertices[0], results.model.faces)
    assert np.allclose(got, want, rtol=1e-9, atol=1e-12)
    assert np.allclose(got[40:45], 0.0, atol=1e-12) and got[45:].max() > 0.01


def test_cloud_distances_square_to_the_fits_point_cloud_term(results, data) -> None:
    # L_pc is the mean squared distance over every cloud point, computed by the core at the result.
    clouds = data.clouds
    assert len(clouds.frame_positions) == N_FRAMES
    mean_squared = np.array([np.mean(d**2) for d in clouds.distances_m])
    assert np.allclose(mean_squared, results.frame_losses(clouds.frame_positions)["point_cloud"], rtol=1e-6)


def test_frames_are_sampled_evenly_within_max_frames(results, session) -> None:
    small = collect_report_data(results, clouds=session.points, max_frames=4, n_threads=1)
    assert list(small.clouds.frame_positions) == [0, 6, 13, 19]
    assert any("4 evenly spaced of the 20" in n for n in small.notes)


# ----------------------------------------------------------------------------- warnings
def test_tiny_iteration_caps_warn_naming_the_batches_frames(data) -> None:
    capped = {w.message.split(":")[0]: w for w in data.warnings if w.kind == "iteration_cap"}
    pose = capped["pose stage, phase 2"]
    assert "cap of 3" in pose.message and "pose_iterations[1]" in pose.message
    assert np.array_equal(np.sort(pose.frames), np.arange(N_FRAMES))  # both batches' cores: every frame
    assert "shape stage, phase 1" in capped


def test_a_fit_that_settles_early_raises_no_iteration_cap_warning(model, session) -> None:
    early = CAPPED.replace(shape_iterations=(40, 40), pose_iterations=(40, 40), early_stop_window=2, relative_tolerance=0.9)
    settled = collect_report_data(_results(model, session, early), clouds=[np.zeros((0, 3))] * N_FRAMES, n_threads=1)
    assert all(len(h.total) < 40 for h in settled.results.history)
    assert not [w for w in settled.warnings if w.kind == "iteration_cap"]
    assert settled.clouds is None and any("no point clouds" in n for n in settled.notes)


def test_lm_stalls_are_in_the_report_naming_the_frames_the_fit_named(model, session) -> None:
    # LM's shape stage on this session stops where a line search still lowers the loss (measured:
    # every shape frame stalls, as in bench/pose_solver.py); the report says so as the fit did.
    lm = CAPPED.replace(shape_solver="lm", shape_iterations=(40, 40))
    report = collect_report_data(_results(model, session, lm), clouds=session.points, n_threads=1)
    stalled = [h for h in report.results.history if h.stalled_frames[-1] > 0]
    assert stalled, "the LM shape stage of this session stalls (measured); the test needs a stall"
    stalls = [w for w in report.warnings if w.kind == "stall"]
    assert len(stalls) == len({(h.stage, h.phase) for h in stalled})
    shape_frames = np.asarray(report.results.shape_frames, dtype=np.int64)
    named = np.unique(np.concatenate([shape_frames[h.stalled_positions] for h in stalled if h.stage == "shape"]))
    shape_stalls = [w for w in stalls if w.message.startswith("shape stage")]
    assert shape_stalls and np.array_equal(np.unique(np.concatenate([w.frames for w in shape_stalls])),
                                           report.results.frame_indices[named])


def test_bone_scales_at_a_bound_warn_naming_the_group(model, results) -> None:
    scales = results.bone_scales.copy()
    upper = model.bone_scale_bounds[1]
    for j in (model.joint_index("knee_l"), model.joint_index("knee_r")):
        scales[j] = upper[j] + 0.01
    warnings = bone_scale_warnings(model, scales, shape_frame_numbers=np.array([3, 7]))
    assert [w.kind for w in warnings] == ["bone_scale_bound"]
    assert "'thigh'" in warnings[0].message and "knee_l" in warnings[0].message and "upper" in warnings[0].message
    assert list(warnings[0].frames) == [3, 7]
    assert not bone_scale_warnings(model, results.bone_scales, shape_frame_numbers=np.array([3, 7]))


def test_rotations_at_a_bound_in_many_frames_warn_with_those_frames(model) -> None:
    rotvecs = np.zeros((40, model.n_joints, 3))
    elbow = model.joint_index("elbow_l")
    axis = int(np.flatnonzero(model.dof_masks[elbow])[0])
    rotvecs[::4, elbow, axis] = model.rotvec_bounds[1][elbow, axis]  # 25 % of the frames
    frozen = ~model.dof_masks
    rotvecs[:, frozen] = 0.0  # frozen components read 0, whatever their bounds
    warnings = rotation_bound_warnings(model, rotvecs, np.arange(40) + 500)
    assert len(warnings) == 1 and "'elbow_l'" in warnings[0].message and "25%" in warnings[0].message
    assert list(warnings[0].frames) == list(range(500, 540, 4))
    rotvecs[::4] = 0.0
    rotvecs[0, elbow, axis] = model.rotvec_bounds[1][elbow, axis]  # one frame in 40: not "many"
    assert not rotation_bound_warnings(model, rotvecs, np.arange(40))


def test_robust_loss_outliers_name_their_frames(rng) -> None:
    losses = 100.0 + rng.normal(0.0, 5.0, 200)
    losses[[17, 150]] = [400.0, 1000.0]
    warnings = loss_outlier_warnings({"keypoints": losses, "point_cloud": np.zeros(200)}, np.arange(200) * 2, {"keypoints": "px²"})
    assert [w.kind for w in warnings] == ["keypoint_loss"]
    assert list(warnings[0].frames) == [34, 300] and "px²" in warnings[0].message
    assert describe_frames(np.array([1, 2, 3, 7, 9, 10])) == "1–3, 7, 9–10 (6 frames)"


def test_a_partial_store_uses_only_finished_frames_and_says_so(results, session) -> None:
    done = np.ones(N_FRAMES, dtype=bool)
    done[12:] = False
    partial = dataclasses.replace(results, frames_done=done)
    data = collect_report_data(partial, clouds=session.points, n_threads=1)
    assert data.finished.max() == 11 and data.clouds.frame_positions.max() == 11
    assert data.keypoints.frame_positions.max() == 11 and len(data.frame_losses["keypoints"]) == 12
    unfinished = [w for w in data.warnings if w.kind == "unfinished"]
    assert len(unfinished) == 1 and list(unfinished[0].frames) == list(range(12, N_FRAMES))
    with pytest.raises(ValueError, match="no finished frame"):
        collect_report_data(dataclasses.replace(results, frames_done=np.zeros(N_FRAMES, dtype=bool)))


def test_results_without_2d_inputs_skip_those_figures_with_a_note(results) -> None:
    bare = dataclasses.replace(results, _keypoints_2d=None)
    data = collect_report_data(bare, clouds=None, n_threads=1)
    assert data.keypoints is None and any("2D keypoint inputs" in n for n in data.notes)
    assert any("no point clouds (none were given" in n for n in data.notes)


# ----------------------------------------------------------------------------- figures and page
def _visible_tick_boxes(ax, axis, renderer):
    low, high = sorted(axis.get_view_interval())
    labels = [t.label1 for t in axis.get_major_ticks() if low - 1e-9 <= t.get_loc() <= high + 1e-9]
    return [t.get_window_extent(renderer) for t in labels if t.get_visible() and t.get_text()]


def test_figures_print_at_8_pt_or_more_without_overlapping_tick_labels(drawn) -> None:
    from matplotlib.text import Text

    specs = drawn[3]
    assert {s.name for s in specs} == {
        "loss_curves", "cloud_distances", "triangulation_distances", "reprojection_errors",
        "pca_variance", "pca_scores", "pca_poses", "joint_angles",
    }
    for spec in specs:
        figure = spec.figure
        assert figure.get_size_inches()[0] <= 7.0 + 1e-9, spec.name
        # As last drawn for the PNG; the layout was frozen before the SVG was written.
        renderer = figure.canvas.get_renderer()
        texts = [t for t in figure.findobj(Text) if t.get_visible() and t.get_text().strip()]
        assert texts and min(t.get_fontsize() for t in texts) >= 8.0, spec.name
        drawn = [ax for ax in figure.axes if ax.has_data()]
        for ax in figure.axes:
            # Every panel's axes are labelled, on it or on a panel of its row (y) and column (x).
            grid = ax.get_subplotspec()
            if ax.has_data():
                assert any(o.get_ylabel() for o in drawn if o.get_subplotspec().rowspan == grid.rowspan), spec.name
                assert any(o.get_xlabel() for o in drawn if o.get_subplotspec().colspan == grid.colspan), spec.name
            for axis, horizontal in ((ax.xaxis, True), (ax.yaxis, False)):
                boxes = sorted(_visible_tick_boxes(ax, axis, renderer), key=lambda b: b.x0 if horizontal else b.y0)
                for first, second in zip(boxes, boxes[1:]):
                    assert (first.x1 <= second.x0) if horizontal else (first.y1 <= second.y0), f"{spec.name}: tick labels overlap"
    figures = {s.name: s.figure for s in specs}
    assert figures["joint_angles"].axes[-1].get_xlabel() == "time in recording (s)"
    # Behaviour from the CSV is shaded and named; both fits are on the cloud figure.
    for name in ("pca_scores", "joint_angles"):
        legend = {t.get_text() for lg in figures[name].legends for t in lg.get_texts()}
        assert {"groom", "walk"} <= legend, name
    over_time = figures["cloud_distances"].axes[0]
    assert [line.get_label() for line in over_time.get_lines()] == [
        "with point-cloud term (λ_pc = 1e+07)", "without point-cloud term (λ_pc = 0)"]


def test_untangling_removes_overlapping_category_labels() -> None:
    from armo.report.figure_style import new_figure, untangle_tick_labels

    figure = new_figure(3.0, 3.0)
    ax = figure.subplots()
    names = [f"camera_{i:02d}" for i in range(30)]
    ax.bar(range(30), np.arange(30.0))
    ax.set_xticks(range(30), names)
    ax.set_xlabel("camera")
    ax.set_ylabel("value (px)")
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()

    def overlaps() -> bool:
        boxes = sorted(_visible_tick_boxes(ax, ax.xaxis, renderer), key=lambda b: b.x0)
        return any(a.x1 > b.x0 for a, b in zip(boxes, boxes[1:]))

    assert overlaps()
    untangle_tick_labels(figure)
    assert not overlaps() and ax.get_xticklabels()[0].get_rotation() == 90


def test_png_and_svg_files_are_written_at_the_stated_size(written) -> None:
    import matplotlib.image

    assert len(written.figures) == 8
    for name, paths in written.figures.items():
        assert set(paths) == {"png", "svg"}
        width, height = written.figure_sizes_px[name]
        image = matplotlib.image.imread(paths["png"])
        assert image.shape[:2] == (height, width), name
        assert np.std(image[..., :3]) > 0.05, f"{name} is blank"
        root = ElementTree.parse(paths["svg"]).getroot()
        assert root.tag.endswith("svg"), name


def test_page_is_self_contained_and_lists_numbers_and_warnings(written) -> None:
    import matplotlib.image

    page = written.page.read_text(encoding="utf-8")
    sources = re.findall(r'(?:src|href)\s*=\s*"([^"]*)"', page)
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources)
    assert not re.search(r"https?://|file:|<script|<link", page)
    assert str(written.output_dir) not in page  # no path to the report's own files
    images = [base64.b64decode(s.split(",", 1)[1]) for s in sources]
    assert len(images) == len(written.figures)
    for image, (name, size) in zip(images, written.figure_sizes_px.items()):
        assert matplotlib.image.imread(io.BytesIO(image), format="png").shape[:2] == size[::-1], name
    for warning in written.warnings:
        assert warning.message.replace("'", "&#x27;") in page
    assert f"Warnings ({len(written.warnings)})" in page and "cap of 3" in page
    numbers = written.numbers
    median_px = numbers["reprojection_px"]["all"]["median"]
    assert f"{median_px:.3g}" in page and "front_left_ir_left" in page and "σ = " in page
    assert set(numbers["cloud_to_mesh_mm"]) == {"with point-cloud term (λ_pc = 1e+07)", "without point-cloud term (λ_pc = 0)"}
    saved = json.loads(written.summary.read_text())
    assert saved["numbers"]["frames"]["fitted"] == N_FRAMES and len(saved["warnings"]) == len(written.warnings)


def test_import_armo_stays_free_of_matplotlib() -> None:
    code = "import sys, armo, armo.report, armo.report.cli; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


# ----------------------------------------------------------------------------- the command
def test_report_command_on_a_stored_fit_returns_0_and_writes_the_page(stored, drawn) -> None:
    code, out, files, _ = drawn
    assert code == 0 and files is not None
    output = stored / "report"
    assert files.page == output / "report.html" and str(files.page) in out
    page = files.page.read_text(encoding="utf-8")
    assert "results.h5" in page and "pose batches, summed" in page  # the store's stage timings
    assert "1000–1019" in page  # warnings name recording frames
    saved = json.loads(files.summary.read_text())
    assert saved["numbers"]["frames"]["first_frame"] == 1000
    assert [e["frames"] for e in saved["numbers"]["cloud_to_mesh_mm"].values()] == [12, 12]
    assert sorted(p.name for p in (output / "figures").iterdir()) == sorted(f"{n}.{f}" for f in ("png", "svg") for n in (
        "loss_curves", "cloud_distances", "triangulation_distances", "reprojection_errors",
        "pca_variance", "pca_scores", "pca_poses", "joint_angles"))


def test_clouds_default_to_the_cloud_file_of_the_fits_session(stored, tmp_path) -> None:
    from armo.results import load_results

    for name in ("calibration.toml", "cam0.csv"):
        (tmp_path / name).write_text("")
    session = tmp_path / "session.toml"
    body = 'calibration = "calibration.toml"\n[keypoints.files]\ncam0 = "cam0.csv"\n'
    session.write_text(body + f'[point_clouds]\nfile = "{stored / "clouds.h5"}"\n')
    results = load_results(stored / "results.h5")
    with_session = dataclasses.replace(results, metadata={**results.metadata, "session": str(session)})
    data = collect_report_data(with_session, max_frames=3, n_threads=1)
    assert list(data.clouds.frame_numbers) == [1000, 1010, 1019]
    assert any(str(stored / "clouds.h5") in n for n in data.notes)
    session.write_text(body)
    data = collect_report_data(with_session, max_frames=3, n_threads=1)
    assert data.clouds is None and any("names no point-cloud file" in n for n in data.notes)


def test_add_report_parser_works_on_argparse_subparsers(stored) -> None:
    parser = argparse.ArgumentParser(prog="armo-fit")
    sub = parser.add_subparsers(dest="command", required=True)
    report_cli.add_report_parser(sub)
    args = parser.parse_args(["report", str(stored / "results.h5"), "--format", "png,svg", "--max-frames", "7"])
    assert args.run is report_cli.run_report and args.max_frames == 7 and args.output is None


def test_behaviour_csv_maps_frame_numbers_and_names_bad_columns(stored, tmp_path) -> None:
    labels = read_behaviour_csv(stored / "behaviour.csv", np.arange(N_FRAMES) + 1000)
    assert list(labels[:4]) == ["groom", "", "groom", ""] and labels[10] == "walk"
    bad = tmp_path / "bad.csv"
    bad.write_text("time,label\n1,walk\n")
    with pytest.raises(ValueError, match="'frame' and 'behaviour'"):
        read_behaviour_csv(bad, np.arange(3))


def test_a_file_that_is_not_a_results_store_is_a_clear_error(tmp_path, capsys) -> None:
    not_a_store = tmp_path / "notes.h5"
    not_a_store.write_text("these are not results\n")
    assert report_cli.main([str(not_a_store), "--output", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert "armo-fit report: error:" in error and str(not_a_store) in error and "HDF5" in error
    assert report_cli.main([str(tmp_path / "missing.h5")]) == 2
    assert "no results store at" in capsys.readouterr().err
    with pytest.raises(ResultsStoreError, match="not a readable HDF5 file"):
        report(not_a_store, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(ValueError, match="unknown figure format"):
        report(not_a_store, tmp_path / "out", formats=("png", "gif"))


def test_armo_report_is_callable_and_import_armo_stays_light(tmp_path, results) -> None:
    import subprocess
    import sys

    import armo

    written = armo.report(results, tmp_path / "called", formats=("png",))
    assert written.page.is_file()
    light = subprocess.run([sys.executable, "-c", "import sys, armo; assert 'matplotlib' not in sys.modules, 'matplotlib'"],
                           capture_output=True, text=True, timeout=120)
    assert light.returncode == 0, light.stderr
