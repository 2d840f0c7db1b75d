"""The report of a fit: figures and one self-contained HTML page (docs/report.md).

::

    from armo.report import report
    files = report("results.h5", "report/", compare="results_without_clouds.h5")
    files.page                      # report/report.html, images embedded
    files.numbers["reprojection_px"]["all"]["median"]

``armo-fit report RESULTS.h5`` does the same from the command line (:mod:`armo.report.cli`).
The steps: :func:`armo.report.collect.collect_report_data` computes every number (NumPy, with
the core's projection, triangulation and nearest-triangle queries), :func:`build_figures` draws
them (matplotlib, imported only here), :func:`report` writes the figures, ``report.json`` and
``report.html``.
"""

from __future__ import annotations

import json
import os
import sys
import types
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Optional, Sequence, Union

from armo.report.collect import DEFAULT_MAX_MESH_FRAMES, TERM_UNITS, Progress, ReportData, collect_report_data
from armo.report.fit_warnings import FitWarning
from armo.report.inputs import CloudsLike, ResultsLike

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["FigureSpec", "ReportData", "ReportFiles", "build_figures", "collect_report_data", "report"]

PathLike = Union[str, "os.PathLike[str]"]


@dataclass(frozen=True)
class FigureSpec:
    """A drawn figure: file name stem, title, caption and the figure itself."""

    name: str
    title: str
    caption: str
    figure: "Figure"


@dataclass(frozen=True)
class ReportFiles:
    """What :func:`report` wrote, and the numbers it computed.

    Attributes:
        output_dir: the report's folder.
        page: the self-contained HTML page (``report.html``).
        summary: the numbers and warnings as JSON (``report.json``).
        figures: figure name → format → file (under ``output_dir/figures``).
        figure_sizes_px: figure name → (width, height) of its PNG, pixels.
        numbers: see :func:`armo.report.summary.summary_numbers`.
        warnings: the findings, each naming recording frames.
        notes: what was sampled or left out, and why.
    """

    output_dir: Path
    page: Path
    summary: Path
    figures: Mapping[str, Mapping[str, Path]]
    figure_sizes_px: Mapping[str, tuple[int, int]]
    numbers: Mapping[str, Any]
    warnings: tuple[FitWarning, ...]
    notes: tuple[str, ...]


def build_figures(data: ReportData) -> list[FigureSpec]:
    """Every figure the data allow, in page order (their tick labels untangled)."""
    from armo.report.figure_style import LONG_SERIES, untangle_tick_labels
    from armo.report.figures import cloud_distance_figure, loss_curves_figure, reprojection_error_figure, triangulation_distance_figure
    from armo.report.pose_figures import joint_angles_figure, pca_poses_figure, pca_scores_figure, pca_variance_figure

    results = data.results
    series_frames = results.frame_indices[data.series_positions]
    shaded = ", behaviour segments shaded" if data.behaviour is not None else ""
    if len(series_frames) > LONG_SERIES:
        shaded += (f"; the {len(series_frames)} frames are drawn as {LONG_SERIES // 2} runs of consecutive frames, each as its "
                   "median (line) in its 10–90 % band")
    specs = []
    if results.history:
        specs.append(FigureSpec(
            "loss_curves", "Loss over iterations",
            "Each loss term (unweighted mean over the stage's frames; total L weighted) per iteration, log scale, for the "
            "shape stage (per round) and every pose batch; phase 2 continues phase 1's iteration count.",
            loss_curves_figure(results.history, TERM_UNITS),
        ))
    fits = [f for f in (data.clouds, data.compare_clouds) if f is not None]
    if fits:
        specs.append(FigureSpec(
            "cloud_distances", "Cloud-to-mesh distances",
            f"Distance from each point-cloud point to the nearest point of the fitted mesh surface (mm), per frame "
            f"(median, 25–75 % and 5–95 % bands over the frame's points; {len(fits[0].frame_positions)} frames), and over all "
            "points (right; axis cut at 1.1 × the 99th percentile)"
            + ("; orange: the comparison fit on the same clouds." if len(fits) > 1 else "."),
            cloud_distance_figure(fits, results.fps),
        ))
    if data.keypoints is not None:
        specs.append(FigureSpec(
            "triangulation_distances", "Triangulated vs mesh keypoints",
            "Distance (mm) between each keypoint triangulated from the 2D detections alone (robust, confidence-weighted, "
            "the fit's outlier threshold) and the fitted mesh's keypoint; box 25–75 %, line median, whiskers 5–95 %.",
            triangulation_distance_figure(data.keypoints.triangulation_distances_m, results.keypoint_names),
        ))
        specs.append(FigureSpec(
            "reprojection_errors", "Reprojection errors",
            "Distance (px) between each detection with confidence > 0 and the fitted mesh keypoint projected into that "
            "camera, per camera (top) and per keypoint (bottom); box 25–75 %, line median, whiskers 5–95 %.",
            reprojection_error_figure(data.keypoints.reprojection_errors_px, results.cameras.names, results.keypoint_names),
        ))
    if data.pca is not None:
        pca = data.pca
        specs.append(FigureSpec(
            "pca_variance", "Posture PCA: variance explained",
            f"PCA of the positions of {len(pca.joint_names)} joints (tail left out) in the root joint's frame (root "
            "translation and root rotation removed): variance explained per component and cumulatively (%).",
            pca_variance_figure(pca),
        ))
        specs.append(FigureSpec(
            "pca_scores", "Posture PCA: scores over time",
            f"Coordinates (mm) of each frame's posture along the first principal components{shaded}.",
            pca_scores_figure(pca, series_frames, results.fps, data.behaviour, results.frame_indices),
        ))
        specs.append(FigureSpec(
            "pca_poses", "Posture PCA: what each component does",
            "The mean posture (grey) and the postures 2 SD below (blue) and above (red) the mean along each of the first "
            "components, as skeletons (joints joined to their parents) from the side (x forward, z up) and the top "
            "(x forward, y to the animal's left), mm, root frame.",
            pca_poses_figure(pca),
        ))
    specs.append(FigureSpec(
        "joint_angles", "Joint angles over time",
        "Rotation angle of each joint relative to its rest rotation, ‖θ_j‖ (°), one panel per chain of the skeleton "
        f"(root left out: its angle is the body's orientation){shaded}.",
        joint_angles_figure(
            data.joint_angles_deg, series_frames, results.fps, joint_names=results.joint_names,
            parents=results.model.parents, behaviour=data.behaviour, all_frame_numbers=results.frame_indices,
        ),
    ))
    for spec in specs:
        untangle_tick_labels(spec.figure)
    return specs


def _formats(formats: Sequence[str]) -> tuple[str, ...]:
    from armo.report.figure_style import FORMATS

    chosen = tuple(dict.fromkeys(f.strip().lower().lstrip(".") for f in ([formats] if isinstance(formats, str) else formats)))
    unknown = [f for f in chosen if f not in FORMATS]
    if unknown:
        raise ValueError(f"unknown figure format(s) {unknown}; choose from {list(FORMATS)}")
    return chosen


def report(
    results: ResultsLike,
    output_dir: PathLike,
    *,
    compare: Optional[ResultsLike] = None,
    clouds: CloudsLike = None,
    behaviour: Optional[Sequence[Any]] = None,
    behaviour_names: Optional[Union[Sequence[str], Mapping[Any, str]]] = None,
    formats: Sequence[str] = ("png", "svg"),
    max_frames: int = DEFAULT_MAX_MESH_FRAMES,
    n_threads: Optional[int] = None,
    progress: Optional[Progress] = None,
) -> ReportFiles:
    """Writes the report of a fit: figures, ``report.json`` and a self-contained ``report.html``.

    Args:
        results: an :class:`armo.Results` or the path of a results store.
        output_dir: the folder to write (created; files in it are replaced).
        compare: another fit of the same frames (e.g. without the point-cloud term), overlaid on
            the cloud-to-mesh figure.
        clouds: None (the cloud file of the session named in ``results.metadata["session"]``,
            when there is one), a cloud file's path, or one (P_t, 3) array per fitted frame,
            metres, world frame.
        behaviour: (T,) labels of the fitted frames (integers named by ``behaviour_names``, or
            strings), shaded on the time-series figures.
        formats: figure files to write: "png", "svg", "pdf" (the page embeds PNGs regardless).
        max_frames: frames whose mesh is posed for the cloud-to-mesh distances (evenly spaced).
        n_threads: threads of the native queries (None: every core); numbers do not depend on it.
        progress: called as ``progress(step, done, total)``.

    Raises:
        FileNotFoundError: ``results`` (or ``compare``, ``clouds``) names no file.
        ResultsStoreError: a path that is not an armo results store.
        ValueError: bad ``formats`` or ``max_frames``, or results with no finished frame.
    """
    from armo.report.figure_style import PNG_DPI, save_figure
    from armo.report.page import PageFigure, render_page
    from armo.report.summary import json_ready, summary_numbers

    chosen = _formats(formats)
    report_progress = progress or (lambda step, done, total: None)
    data = collect_report_data(
        results, compare=compare, clouds=clouds, behaviour=behaviour, behaviour_names=behaviour_names,
        max_frames=max_frames, n_threads=n_threads, progress=report_progress,
    )
    output = Path(output_dir)
    figure_dir = output / "figures"
    figure_dir.mkdir(parents=True, exist_ok=True)

    report_progress("figures", 0, 1)
    specs = build_figures(data)
    written, sizes, page_figures = {}, {}, []
    for i, spec in enumerate(specs):
        written[spec.name], png = save_figure(spec.figure, figure_dir / spec.name, chosen)
        width_in, height_in = spec.figure.get_size_inches()
        sizes[spec.name] = (int(round(width_in * PNG_DPI)), int(round(height_in * PNG_DPI)))
        page_figures.append(PageFigure(spec.name, spec.title, spec.caption, png, float(width_in)))
        report_progress("figures", i + 1, len(specs))

    numbers = summary_numbers(data)
    metadata = data.results.metadata
    sources = {
        "results store": str(data.store_path) if data.store_path else "in memory",
        "session file": metadata.get("session", ""),
        "comparison fit": str(compare) if isinstance(compare, (str, os.PathLike)) else ("given" if compare is not None else ""),
        "armo version of the fit": metadata.get("software_version", ""),
        "fitted (UTC)": metadata.get("created_utc", ""),
    }
    title = f"armo report: {data.store_path.name}" if data.store_path else "armo report"
    page = output / "report.html"
    page.write_text(render_page(title, numbers, page_figures, data.warnings, data.notes, sources), encoding="utf-8")
    summary = output / "report.json"
    summary.write_text(json.dumps(json_ready({
        "numbers": numbers, "warnings": [w.to_dict() for w in data.warnings], "notes": list(data.notes),
    }), indent=1), encoding="utf-8")
    report_progress("page", 1, 1)
    return ReportFiles(
        output_dir=output, page=page, summary=summary, figures=written, figure_sizes_px=sizes,
        numbers=numbers, warnings=data.warnings, notes=data.notes,
    )


class _CallableModule(types.ModuleType):
    """Makes ``armo.report(results, output_dir, ...)`` call :func:`report`: the package and its
    main function share the name, and a user reaches for the shorter one."""

    def __call__(self, *args: Any, **kwargs: Any) -> ReportFiles:
        return report(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
