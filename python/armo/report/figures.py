"""Figures of how well a fit went: loss curves, cloud-to-mesh distances, keypoint errors.

Each function takes the numbers it draws (from :mod:`armo.report.statistics`) and returns a
:class:`matplotlib.figure.Figure` (see :mod:`armo.report.figure_style` for sizes and fonts).
Lengths are drawn in millimetres and pixels; the numbers stay in metres.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping, Optional, Sequence

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from armo.report.figure_style import PAGE_WIDTH_IN, category_colours, category_ticks, new_figure, log_ticks, styled, time_axis
from armo.report.statistics import percentiles

if TYPE_CHECKING:
    from armo.fitting import LossHistory
    from armo.report.collect import CloudStatistics

__all__ = [
    "cloud_distance_figure",
    "loss_curves_figure",
    "reprojection_error_figure",
    "triangulation_distance_figure",
]

MM_PER_M = 1e3
#: Points of a pooled distribution given to a violin's density estimate (evenly subsampled).
_VIOLIN_SAMPLES = 20_000
_PHASE_COLOURS = {1: "tab:blue", 2: "tab:orange"}
_FIT_COLOURS = ("tab:blue", "tab:orange")
_TERM_TITLES = {
    "total": "total L", "keypoints": "keypoints", "point_cloud": "point cloud", "rotvec_bounds": "rotation bounds",
    "rest_pose": "rest pose", "temporal": "temporal", "bone_scale_bounds": "bone-scale bounds",
}


def _positive(values: np.ndarray) -> bool:
    values = np.asarray(values, dtype=np.float64)
    return bool(np.any(np.isfinite(values) & (values > 0)))


def _phase_polylines(runs: Sequence["LossHistory"], name: str) -> dict[int, list[np.ndarray]]:
    """phase → polylines (n, 2) of iteration and value > 0 (a log scale shows no 0), each phase
    of a batch starting where its previous phase stopped."""
    lines: dict[int, list[np.ndarray]] = {}
    offset: dict[int, int] = {}
    for h in runs:
        values = np.asarray(h.total if name == "total" else h.terms[name], dtype=np.float64)
        start = offset.get(h.batch, 0)
        offset[h.batch] = start + len(values)
        x = np.arange(start, start + len(values), dtype=np.float64)
        shown = np.isfinite(values) & (values > 0)
        breaks = np.flatnonzero(np.diff(shown.astype(np.int8)) != 0) + 1
        for piece_x, piece_y, piece_shown in zip(np.split(x, breaks), np.split(values, breaks), np.split(shown, breaks)):
            if piece_shown.all():
                lines.setdefault(h.phase, []).append(np.column_stack([piece_x, piece_y]))
    return lines


@styled
def loss_curves_figure(history: Sequence["LossHistory"], units: Mapping[str, str]) -> Figure:
    """Loss per iteration (log scale): one row per term, one column per stage; every batch
    (pose) or round (shape) is a line, phase 2 continuing phase 1's iterations.

    Terms that stay 0 in every stage (no clouds, bounds never touched) are left out.
    """
    stages = [s for s in ("shape", "pose") if any(h.stage == s for h in history)]
    names = ["total"] + [n for n in (history[0].terms if history else {}) if any(_positive(h.terms[n]) for h in history)]
    figure = new_figure(PAGE_WIDTH_IN, 0.6 + 1.35 * len(names))
    axes = figure.subplots(len(names), len(stages), squeeze=False, sharex="col")
    for column, stage in enumerate(stages):
        runs = [h for h in history if h.stage == stage]
        units_of = max(len({h.batch for h in runs}), 1)
        alpha = float(np.clip(1.5 / np.sqrt(units_of), 0.15, 1.0))
        for row, name in enumerate(names):
            ax = axes[row, column]
            # One collection per phase: an hour of video has hundreds of batches.
            for phase, lines in _phase_polylines(runs, name).items():
                ax.add_collection(LineCollection(lines, colors=_PHASE_COLOURS.get(phase, "grey"), alpha=alpha,
                                                 linewidths=1.0, rasterized=units_of > 50))
            values = np.concatenate([h.total if name == "total" else h.terms[name] for h in runs])
            positive = values[np.isfinite(values) & (values > 0)]
            if positive.size:
                ax.set_yscale("log")
                ax.autoscale_view()
                log_ticks(ax, float(positive.min()), float(positive.max()))
            else:
                ax.text(0.5, 0.5, "0 throughout", transform=ax.transAxes, ha="center", va="center")
                ax.set_yticks([])
            unit = units.get(name, "")
            if column == 0:
                ax.set_ylabel(f"{_TERM_TITLES.get(name, name)}" + (f" ({unit})" if unit else ""))
            if row == 0:
                what = "round(s)" if stage == "shape" else "batch(es)"
                ax.set_title(f"{stage} stage ({units_of} {what})")
            if row == len(names) - 1:
                ax.set_xlabel("iteration")
    handles = [Line2D([], [], color=c, label=f"phase {p}") for p, c in _PHASE_COLOURS.items()]
    figure.legend(handles=handles, loc="outside upper center", ncols=2)
    return figure


def _mm(samples: Sequence[np.ndarray]) -> list[np.ndarray]:
    return [np.asarray(s, dtype=np.float64) * MM_PER_M for s in samples]


def _pooled(samples: Sequence[np.ndarray]) -> np.ndarray:
    pooled = np.concatenate([np.asarray(s, dtype=np.float64).ravel() for s in samples]) if len(samples) else np.zeros(0)
    pooled = np.sort(pooled[np.isfinite(pooled)])
    if pooled.size > _VIOLIN_SAMPLES:
        pooled = pooled[np.linspace(0, pooled.size - 1, _VIOLIN_SAMPLES).astype(np.int64)]
    return pooled


def _violins(ax: Any, samples: Sequence[np.ndarray], colours: Sequence[object], names: Sequence[str]) -> None:
    """Violins of each sample (one per position, empty ones left blank) with the median marked."""
    positions = [i for i, s in enumerate(samples) if len(s) >= 2]
    if positions:
        parts = ax.violinplot([samples[i] for i in positions], positions=positions, showmedians=True, showextrema=False,
                              widths=0.8)
        for body, i in zip(parts["bodies"], positions):
            body.set_facecolor(colours[i])
            body.set_edgecolor("black")
            body.set_linewidth(0.5)
            body.set_alpha(0.7)
        parts["cmedians"].set_color("black")
    category_ticks(ax, names, 1.5)


def _short_label(label: str) -> str:
    """A tick label for a fit's legend label (see ``collect.fit_label``)."""
    if label.startswith("with point-cloud"):
        return "with λ_pc"
    if label.startswith("without point-cloud"):
        return "λ_pc = 0"
    return label if len(label) <= 12 else label[:11] + "…"


@styled
def cloud_distance_figure(fits: Sequence["CloudStatistics"], fps: Optional[float]) -> Figure:
    """Cloud-to-mesh distance per frame (median, 25–75 % and 5–95 % bands) over time, and the
    distribution of every point's distance, for one fit or two (the paper's Fig. 5: with and
    without the point-cloud term)."""
    figure = new_figure(PAGE_WIDTH_IN, 2.8)
    over_time, pooled_ax = figure.subplots(1, 2, width_ratios=(3, 1))
    top_mm = 0.0
    for fit, colour in zip(fits, _FIT_COLOURS):
        distances_mm = _mm(fit.distances_m)
        bands = percentiles(distances_mm, (5, 25, 50, 75, 95))
        order = np.argsort(fit.frame_numbers)
        x, x_label = time_axis(fit.frame_numbers[order], fps)
        bands = bands[order]
        over_time.fill_between(x, bands[:, 0], bands[:, 4], color=colour, alpha=0.15, linewidth=0)
        over_time.fill_between(x, bands[:, 1], bands[:, 3], color=colour, alpha=0.3, linewidth=0)
        over_time.plot(x, bands[:, 2], color=colour, marker="o" if len(x) < 30 else None, markersize=2, label=fit.label)
        if np.isfinite(bands[:, 4]).any():
            top_mm = max(top_mm, float(np.nanmax(bands[:, 4])))
    over_time.set_xlabel(x_label)
    over_time.set_ylabel("cloud point to mesh (mm)")
    over_time.set_ylim(0.0, top_mm * 1.1 if top_mm > 0 else None)
    over_time.legend(loc="upper right", title="median, 25–75 %, 5–95 % per frame")
    pooled = [_pooled(_mm(fit.distances_m)) for fit in fits]
    _violins(pooled_ax, pooled, list(_FIT_COLOURS), [_short_label(f.label) for f in fits])
    pooled_ax.set_ylabel("cloud point to mesh (mm)")
    pooled_ax.set_xlabel("fit")
    pooled_ax.set_title("all points")
    tops = [np.percentile(p, 99) for p in pooled if p.size]
    if tops:
        pooled_ax.set_ylim(0.0, max(tops) * 1.1)
    return figure


@styled
def triangulation_distance_figure(distances_m: np.ndarray, keypoint_names: Sequence[str]) -> Figure:
    """Distance between triangulated and mesh keypoints, per keypoint (box: 25–75 %, line:
    median, whiskers: 5–95 %), in millimetres."""
    figure = new_figure(PAGE_WIDTH_IN, 2.8)
    ax = figure.subplots()
    colours = category_colours(keypoint_names)
    samples = [d[np.isfinite(d)] for d in np.asarray(distances_m, dtype=np.float64).T * MM_PER_M]
    _boxes(ax, samples, [colours[n] for n in keypoint_names], keypoint_names)
    ax.set_ylabel("triangulated to mesh keypoint (mm)")
    ax.set_xlabel("keypoint")
    return figure


def _boxes(ax: Any, samples: Sequence[np.ndarray], colours: Sequence[object], names: Sequence[str]) -> None:
    """Box plots at positions 0..n-1 (25–75 %, median, 5–95 % whiskers, no fliers); empty samples
    get an "n = 0" mark."""
    present = [i for i, s in enumerate(samples) if len(s)]
    if present:
        parts = ax.boxplot(
            [samples[i] for i in present], positions=present, widths=0.6, whis=(5, 95), showfliers=False,
            patch_artist=True, medianprops={"color": "black"},
        )
        for box, i in zip(parts["boxes"], present):
            box.set_facecolor(colours[i])
            box.set_alpha(0.8)
    for i, s in enumerate(samples):
        if not len(s):
            ax.text(i, 0.02, "n = 0", transform=ax.get_xaxis_transform(), ha="center", va="bottom", rotation=90)
    category_ticks(ax, names, PAGE_WIDTH_IN - 0.8)
    ax.set_ylim(bottom=0.0)


@styled
def reprojection_error_figure(errors_px: np.ndarray, camera_names: Sequence[str], keypoint_names: Sequence[str]) -> Figure:
    """Reprojection error of the mesh's keypoints (pixels) per camera (top) and per keypoint
    (bottom), over every detection with confidence > 0."""
    errors_px = np.asarray(errors_px, dtype=np.float64)
    figure = new_figure(PAGE_WIDTH_IN, 5.2)
    per_camera, per_keypoint = figure.subplots(2, 1)
    cameras = category_colours(camera_names)
    by_camera = [e[np.isfinite(e)] for e in np.moveaxis(errors_px, 1, 0).reshape(len(camera_names), -1)]
    _boxes(per_camera, by_camera, [cameras[n] for n in camera_names], camera_names)
    per_camera.set_ylabel("reprojection error (px)")
    per_camera.set_xlabel("camera")
    keypoints = category_colours(keypoint_names)
    by_keypoint = [e[np.isfinite(e)] for e in np.moveaxis(errors_px, 2, 0).reshape(len(keypoint_names), -1)]
    _boxes(per_keypoint, by_keypoint, [keypoints[n] for n in keypoint_names], keypoint_names)
    per_keypoint.set_ylabel("reprojection error (px)")
    per_keypoint.set_xlabel("keypoint")
    return figure
