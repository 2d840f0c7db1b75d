"""Figures of posture: the posture PCA (variance, scores over time, poses along each
component) and joint angles over time, with behaviour segments shaded when given."""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from armo.report.figure_style import PAGE_WIDTH_IN, category_colours, new_figure, plot_series, shade_behaviour, styled, time_axis
from armo.report.pose_pca import PosePCA

__all__ = ["joint_angles_figure", "joint_chains", "pca_poses_figure", "pca_scores_figure", "pca_variance_figure"]

MM_PER_M = 1e3
#: Components drawn in the score and pose figures.
SHOWN_COMPONENTS = 4
#: Components drawn in the variance figure.
_VARIANCE_COMPONENTS = 12
#: (horizontal, vertical) coordinates of each view, in the root frame (x nose, y left, z up).
_VIEWS = {"side": (0, 2), "top": (0, 1)}
_AXIS_NAMES = "xyz"


def _behaviour_legend(figure: Figure, handles: list) -> None:
    if handles:
        figure.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 6), title="behaviour")


def _behaviour_colours(labels: Optional[np.ndarray]) -> dict:
    names = sorted({str(v) for v in labels if v != ""}) if labels is not None else []
    return category_colours(names, light=True)


@styled
def pca_variance_figure(pca: PosePCA) -> Figure:
    """Variance explained by each of the first components (bars) and cumulatively (line), in %."""
    figure = new_figure(PAGE_WIDTH_IN / 2, 2.6)
    ax = figure.subplots()
    n = min(_VARIANCE_COMPONENTS, len(pca.explained_variance_ratio))
    ratio = 100 * pca.explained_variance_ratio[:n]
    components = np.arange(1, n + 1)
    ax.bar(components, ratio, color="tab:blue", label="per component")
    ax.plot(components, np.cumsum(100 * pca.explained_variance_ratio)[:n], color="tab:orange", marker="o", markersize=3, label="cumulative")
    ax.set_xticks(components)
    ax.set_xlabel("principal component")
    ax.set_ylabel("variance explained (%)")
    ax.set_ylim(0, 100)
    ax.legend(loc="center right")
    return figure


@styled
def pca_scores_figure(
    pca: PosePCA, frame_numbers: np.ndarray, fps: Optional[float], behaviour: Optional[np.ndarray] = None,
    all_frame_numbers: Optional[np.ndarray] = None,
) -> Figure:
    """Scores of the first components over time (mm), one panel each.

    Args:
        frame_numbers: (T',) recording frame numbers of the PCA's frames.
        behaviour, all_frame_numbers: (T,) labels and frame numbers of every fitted frame.
    """
    n = min(SHOWN_COMPONENTS, pca.scores_m.shape[1])
    figure = new_figure(PAGE_WIDTH_IN, 0.7 + 1.2 * n)
    axes = figure.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    x, x_label = time_axis(frame_numbers, fps)
    colours = _behaviour_colours(behaviour)
    handles: list = []
    for i, ax in enumerate(axes):
        plot_series(ax, x, pca.scores_m[:, i] * MM_PER_M, color=f"C{i}")
        ax.set_ylabel(f"PC{i + 1} (mm)")
        if behaviour is not None and all_frame_numbers is not None:
            handles = shade_behaviour(ax, behaviour, all_frame_numbers, fps, colours)
    axes[-1].set_xlabel(x_label)
    _behaviour_legend(figure, handles)
    return figure


def _segments(joints: np.ndarray, parents: np.ndarray, view: tuple[int, int]) -> np.ndarray:
    """(J-1, 2, 2) bone segments of a (J, 3) skeleton, projected on two axes."""
    children = np.flatnonzero(parents >= 0)
    return np.stack([joints[children][:, view], joints[parents[children]][:, view]], axis=1)


@styled
def pca_poses_figure(pca: PosePCA, standard_deviations: float = 2.0) -> Figure:
    """The mean posture and the postures ± ``standard_deviations`` SD along each of the first
    components, as skeletons seen from the side (x–z) and from the top (x–y), in mm."""
    n = min(SHOWN_COMPONENTS, pca.scores_m.shape[1])
    figure = new_figure(PAGE_WIDTH_IN, 0.6 + 1.7 * n)
    axes = figure.subplots(n, len(_VIEWS), squeeze=False)
    sd = pca.standard_deviations_m
    poses = {}
    for i in range(n):
        step = np.zeros(i + 1)
        step[i] = standard_deviations * sd[i]
        poses[i] = {"−": pca.reconstruct(-step) * MM_PER_M, "+": pca.reconstruct(step) * MM_PER_M}
    mean_mm = pca.mean_m * MM_PER_M
    everything = np.concatenate([mean_mm[None]] + [np.stack(list(p.values())) for p in poses.values()])
    styles = {"mean": ("0.35", 2.0), "−": ("tab:blue", 1.2), "+": ("tab:red", 1.2)}
    for i in range(n):
        for column, (view_name, view) in enumerate(_VIEWS.items()):
            ax = axes[i, column]
            for key, joints in (("mean", mean_mm), ("−", poses[i]["−"]), ("+", poses[i]["+"])):
                colour, width = styles[key]
                ax.add_collection(LineCollection(_segments(joints, pca.parents, view), colors=colour, linewidths=width))
                ax.plot(joints[:, view[0]], joints[:, view[1]], "o", color=colour, markersize=2)
            low = everything[..., list(view)].reshape(-1, 2).min(axis=0) - 3.0
            high = everything[..., list(view)].reshape(-1, 2).max(axis=0) + 3.0
            ax.set_xlim(low[0], high[0])
            ax.set_ylim(low[1], high[1])
            ax.set_aspect("equal")
            ax.set_xlabel(f"{_AXIS_NAMES[view[0]]} (mm)")
            ax.set_ylabel(f"{_AXIS_NAMES[view[1]]} (mm)")
            share = 100 * pca.explained_variance_ratio[i]
            ax.set_title(f"PC{i + 1} ({share:.0f} % of variance), {view_name}")
    handles = [
        Line2D([], [], color=styles["mean"][0], lw=2, label="mean posture"),
        Line2D([], [], color=styles["−"][0], label=f"mean − {standard_deviations:g} SD"),
        Line2D([], [], color=styles["+"][0], label=f"mean + {standard_deviations:g} SD"),
    ]
    figure.legend(handles=handles, loc="outside upper center", ncols=3)
    return figure


def joint_chains(parents: np.ndarray) -> list[list[int]]:
    """The kinematic tree cut at its branchings, root left out: each chain runs from a branch's
    first joint while joints have one child (a limb, the neck and head, the tail)."""
    parents = np.asarray(parents, dtype=np.int64)
    children: dict[int, list[int]] = {j: [] for j in range(len(parents))}
    for j, p in enumerate(parents):
        if p >= 0:
            children[int(p)].append(j)
    stack = [c for root in np.flatnonzero(parents < 0) for c in reversed(children[int(root)])]
    chains = []
    while stack:
        chain = [stack.pop()]
        while len(children[chain[-1]]) == 1:
            chain.append(children[chain[-1]][0])
        chains.append(chain)
        stack.extend(reversed(children[chain[-1]]))
    return chains


@styled
def joint_angles_figure(
    angles_deg: np.ndarray,
    frame_numbers: np.ndarray,
    fps: Optional[float],
    *,
    joint_names: Sequence[str],
    parents: np.ndarray,
    behaviour: Optional[np.ndarray] = None,
    all_frame_numbers: Optional[np.ndarray] = None,
) -> Figure:
    """Rotation angle ‖θ_j‖ of every joint but the root (°) over time, one panel per chain of
    the skeleton (:func:`joint_chains`).

    Args:
        angles_deg: (T', J) degrees. frame_numbers: (T',) their recording frame numbers.
        behaviour, all_frame_numbers: (T,) labels and frame numbers of every fitted frame.
    """
    chains = joint_chains(parents)
    figure = new_figure(PAGE_WIDTH_IN, 0.8 + 1.15 * len(chains))
    axes = figure.subplots(len(chains), 1, sharex=True, squeeze=False)[:, 0]
    x, x_label = time_axis(frame_numbers, fps)
    colours = _behaviour_colours(behaviour)
    handles: list = []
    for ax, chain in zip(axes, chains):
        for k, j in enumerate(chain):
            plot_series(ax, x, angles_deg[:, j], color=f"C{k % 10}", label=joint_names[j])
        ax.set_ylabel("angle (°)")
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.05), ncols=1 + len(chain) // 5, handlelength=1.2)
        if behaviour is not None and all_frame_numbers is not None:
            handles = shade_behaviour(ax, behaviour, all_frame_numbers, fps, colours)
    axes[-1].set_xlabel(x_label)
    _behaviour_legend(figure, handles)
    return figure
