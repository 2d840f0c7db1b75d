"""Pictures of posed meshes (matplotlib, imported here and only here)."""

from __future__ import annotations

import os
from typing import Iterable, Optional, Sequence, Union

import numpy as np

__all__ = ["VIEWS", "draw_mesh", "plot_loss_history", "render_fit_against_truth", "render_views"]

#: Camera directions as (elevation, azimuth) in degrees, for matplotlib's 3D axes; the model
#: frame has +x towards the nose, +y to the animal's left, +z up.
VIEWS = {"side": (0.0, -90.0), "top": (90.0, -90.0), "front": (0.0, 0.0), "oblique": (25.0, -60.0)}

_LIGHT_DIRECTION = np.array([0.4, -0.5, 0.77])


def _shade(triangles: np.ndarray, base_rgb: Sequence[float]) -> np.ndarray:
    """Lambert shading of (F, 3, 3) triangles: (F, 4) RGBA."""
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    light = _LIGHT_DIRECTION / np.linalg.norm(_LIGHT_DIRECTION)
    intensity = 0.35 + 0.65 * np.clip(normals @ light, 0.0, 1.0)
    rgb = np.clip(np.asarray(base_rgb)[None, :] * intensity[:, None], 0.0, 1.0)
    return np.concatenate([rgb, np.ones((len(rgb), 1))], axis=1)


def draw_mesh(
    ax: "object",
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    view: str = "oblique",
    color: Sequence[float] = (0.72, 0.62, 0.55),
    joints: Optional[np.ndarray] = None,
    keypoints: Optional[np.ndarray] = None,
    limits_m: Optional[tuple[np.ndarray, np.ndarray]] = None,
) -> None:
    """Draws one mesh on a matplotlib 3D axis.

    Args:
        vertices: (N, 3) float64, metres.
        faces: (F, 3) int.
        joints: optional (J, 3) metres, drawn as dots.
        keypoints: optional (K, 3) metres, drawn as crosses.
        limits_m: optional (lower, upper) corners of the box to show, metres.
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    mm = 1e3
    triangles = vertices[faces] * mm
    collection = Poly3DCollection(triangles, facecolors=_shade(triangles, color), edgecolors="none")
    ax.add_collection3d(collection)
    if joints is not None:
        ax.scatter(*(joints * mm).T, s=6, c="tab:blue", depthshade=False)
    if keypoints is not None:
        ax.scatter(*(keypoints * mm).T, s=18, c="tab:red", marker="x", depthshade=False)
    lower, upper = limits_m if limits_m is not None else (vertices.min(axis=0), vertices.max(axis=0))
    lower, upper = lower * mm - 2.0, upper * mm + 2.0
    ax.set_xlim(lower[0], upper[0])
    ax.set_ylim(lower[1], upper[1])
    ax.set_zlim(lower[2], upper[2])
    # Equal scale on every axis: the box takes the shape of the data.
    ax.set_box_aspect(tuple(upper - lower), zoom=1.0)
    elevation, azimuth = VIEWS[view]
    ax.view_init(elev=elevation, azim=azimuth)
    if view in ("side", "top", "front"):
        # Orthographic views read like drawings: no panes, a scale bar in the title instead.
        ax.set_proj_type("ortho")
        ax.set_axis_off()
    else:
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")


def render_views(
    path: Union[str, "os.PathLike[str]"],
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    title: str = "",
    views: Iterable[str] = ("side", "top", "front", "oblique"),
    joints: Optional[np.ndarray] = None,
    keypoints: Optional[np.ndarray] = None,
    dpi: int = 110,
) -> None:
    """Writes a PNG with one panel per view of a posed mesh ((N, 3) metres)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    views = list(views)
    columns = 2 if len(views) > 2 else len(views)
    rows = -(-len(views) // columns)
    fig = plt.figure(figsize=(6.0 * columns, 3.6 * rows))
    for i, view in enumerate(views):
        ax = fig.add_subplot(rows, columns, i + 1, projection="3d")
        draw_mesh(ax, vertices, faces, view=view, joints=joints, keypoints=keypoints)
        extent_mm = (vertices.max(axis=0) - vertices.min(axis=0)) * 1e3
        ax.set_title(f"{view} ({extent_mm[0]:.0f} × {extent_mm[1]:.0f} × {extent_mm[2]:.0f} mm)" if i == 0 else view)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def render_fit_against_truth(
    path: Union[str, "os.PathLike[str]"],
    fitted_vertices: np.ndarray,
    truth_vertices: np.ndarray,
    faces: np.ndarray,
    *,
    frames: Sequence[int],
    title: str = "",
    dpi: int = 90,
) -> None:
    """Writes a PNG comparing fitted meshes (left) with the truth (right), one row per frame.

    Args:
        fitted_vertices, truth_vertices: (T', N, 3) metres, world frame, for the frames shown.
        frames: the frame numbers, for the labels.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = len(frames)
    fig = plt.figure(figsize=(10.0, 3.3 * rows))
    both = np.concatenate([fitted_vertices, truth_vertices])
    limits = (both.reshape(-1, 3).min(axis=0), both.reshape(-1, 3).max(axis=0))
    for r, frame in enumerate(frames):
        for c, (vertices, label, colour) in enumerate(
            [(fitted_vertices[r], "fitted", (0.45, 0.62, 0.85)), (truth_vertices[r], "truth", (0.72, 0.62, 0.55))]
        ):
            ax = fig.add_subplot(rows, 2, 2 * r + c + 1, projection="3d")
            draw_mesh(ax, vertices, faces, view="oblique", color=colour, limits_m=limits)
            ax.set_title(f"frame {frame}: {label}")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def plot_loss_history(path: Union[str, "os.PathLike[str]"], history: Sequence["object"], *, dpi: int = 100) -> None:
    """Writes a PNG of the loss per iteration of every stage, phase and batch of a fit
    (``FitResult.history``), on a log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for stage, ax in zip(("shape", "pose"), axes):
        offset: dict[int, int] = {}
        for h in history:
            if h.stage != stage:  # type: ignore[attr-defined]
                continue
            start = offset.get(h.batch, 0)  # type: ignore[attr-defined]
            x = np.arange(start, start + len(h.total))  # type: ignore[attr-defined]
            ax.semilogy(x, h.total, label=f"batch {h.batch}, phase {h.phase}" if stage == "pose" else f"round {h.batch + 1}, phase {h.phase}")  # type: ignore[attr-defined]
            offset[h.batch] = start + len(h.total)  # type: ignore[attr-defined]
        ax.set_title(f"{stage} stage")
        ax.set_xlabel("iteration")
        ax.set_ylabel("loss L")
        if len(ax.lines) <= 8:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
