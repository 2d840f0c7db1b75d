"""The look of the report's figures: print-size fonts, one colour per camera, keypoint and
behaviour, tick labels that never overlap, and saving without pyplot's global state.

Figures are :class:`matplotlib.figure.Figure` objects on an Agg canvas, sized for a journal
page (:data:`PAGE_WIDTH_IN` wide) and built under :data:`STYLE` (no font below
:data:`MIN_FONT_PT` at that size), so a saved figure prints as drawn.
"""

from __future__ import annotations

import functools
import io
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence, TypeVar

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, MaxNLocator, NullLocator

__all__ = [
    "FORMATS",
    "MIN_FONT_PT",
    "PAGE_WIDTH_IN",
    "PNG_DPI",
    "STYLE",
    "behaviour_runs",
    "category_colours",
    "category_ticks",
    "new_figure",
    "png_bytes",
    "LONG_SERIES",
    "binned_series",
    "log_ticks",
    "plot_series",
    "save_figure",
    "shade_behaviour",
    "styled",
    "time_axis",
    "untangle_tick_labels",
]

#: Text width of a two-column journal page, inches (178 mm).
PAGE_WIDTH_IN = 7.0
#: Resolution of saved PNGs (and of rasterised dense artists in SVG/PDF).
PNG_DPI = 200
#: Smallest font anywhere in a figure, points at the saved size.
MIN_FONT_PT = 8.0
#: Formats a figure can be saved in.
FORMATS = ("png", "svg", "pdf")
#: rcParams every figure is built and saved under.
STYLE: dict[str, Any] = {
    "font.size": 8,
    "axes.titlesize": 9,
    "axes.labelsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "legend.fontsize": 8,
    "legend.title_fontsize": 8,
    "figure.titlesize": 10,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "lines.linewidth": 1.0,
    "legend.frameon": False,
    "svg.fonttype": "none",  # text stays text: editable, searchable, and far faster to write
    "svg.hashsalt": "armo-report",  # reproducible ids in SVG files
}

F = TypeVar("F", bound=Callable[..., Any])


def styled(function: F) -> F:
    """Runs a figure-building function under :data:`STYLE` (rcParams are read as artists are made)."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with matplotlib.rc_context(STYLE):
            return function(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def new_figure(width_in: float, height_in: float) -> Figure:
    """An empty figure with constrained layout on an Agg canvas (no pyplot, no global backend),
    at the saved resolution, so that the canvas as drawn is the PNG."""
    figure = Figure(figsize=(width_in, height_in), dpi=PNG_DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def category_colours(names: Sequence[str], *, light: bool = False) -> dict[str, tuple[float, float, float, float]]:
    """One colour per name, by position: the same list gives the same colours in every figure
    (tab10 up to 10 names, tab20 up to 20, evenly spaced on turbo beyond). ``light``: pastel
    colours (Pastel1, Set3) for shading behind lines drawn in the strong ones."""
    n = len(names)
    if light:
        colours = matplotlib.colormaps["Pastel1" if n <= 9 else "Set3"](np.arange(n) % 12)
    elif n <= 10:
        colours = matplotlib.colormaps["tab10"](np.arange(n))
    elif n <= 20:
        colours = matplotlib.colormaps["tab20"](np.arange(n))
    else:
        colours = matplotlib.colormaps["turbo"](np.linspace(0.05, 0.95, n))
    return {name: tuple(float(c) for c in colour) for name, colour in zip(names, colours)}


def category_ticks(ax: Any, names: Sequence[str], axes_width_in: float) -> None:
    """Names as x tick labels at 0..n-1, upright when they would not fit side by side (a guess
    from their length that spares a second draw; :func:`untangle_tick_labels` checks it)."""
    ax.set_xticks(range(len(names)), names)
    # A character of an 8 pt sans-serif font is about 0.55 × 8 pt wide.
    widest_in = max((len(n) for n in names), default=0) * 0.55 * STYLE["xtick.labelsize"] / 72.0
    if names and widest_in > 0.9 * axes_width_in / len(names):
        for label in ax.get_xticklabels():
            label.set_rotation(90)
            label.set_horizontalalignment("center")
    ax.set_xlim(-0.6, len(names) - 0.4)


def time_axis(frame_numbers: np.ndarray, fps: Optional[float]) -> tuple[np.ndarray, str]:
    """x values and axis label of recording frames: seconds when ``fps`` is known, else frames."""
    frame_numbers = np.asarray(frame_numbers, dtype=np.float64)
    if fps:
        return frame_numbers / fps, "time in recording (s)"
    return frame_numbers, "recording frame"


#: Series longer than this are drawn binned (:func:`binned_series`).
LONG_SERIES = 2000


def binned_series(x: np.ndarray, y: np.ndarray, bins: int = LONG_SERIES // 2) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A long series (x, y) as ``bins`` runs of consecutive samples: each run's mean x, and the
    10th, 50th and 90th percentiles of its y (NaN ignored), for a median line in a band.

    At a page's width a line through thousands of samples is a solid smear that costs seconds
    to draw; the band shows the same range and the line the trend.
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    per = -(-len(y) // bins)
    pad = bins * per - len(y)
    ys = np.concatenate([y, np.full(pad, np.nan)]).reshape(bins, per)
    xs = np.concatenate([x, np.full(pad, np.nan)]).reshape(bins, per)
    keep = ~np.isnan(xs).all(axis=1)
    ys, xs = ys[keep], xs[keep]
    # Percentiles of each row's finite values by linear interpolation, as np.percentile does:
    # np.nanpercentile loops in Python over rows. Sorting puts NaN last.
    ordered = np.sort(ys, axis=1)
    count = np.isfinite(ys).sum(axis=1)
    low, median, high = (_row_percentile(ordered, count, q) for q in (10.0, 50.0, 90.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        centres = np.nanmean(xs, axis=1)
    return centres, median, low, high


def _row_percentile(ordered: np.ndarray, count: np.ndarray, q: float) -> np.ndarray:
    """The q-th percentile of the first ``count`` values of each sorted row (NaN where 0)."""
    position = q / 100.0 * np.maximum(count - 1, 0)
    below = np.floor(position).astype(np.int64)
    above = np.minimum(below + 1, np.maximum(count - 1, 0))
    rows = np.arange(len(ordered))
    value = ordered[rows, below] + (ordered[rows, above] - ordered[rows, below]) * (position - below)
    return np.where(count > 0, value, np.nan)


def plot_series(ax: Any, x: np.ndarray, y: np.ndarray, *, color: Any, label: Optional[str] = None) -> None:
    """A time series as a line, or, beyond :data:`LONG_SERIES` samples, as the median line of
    :func:`binned_series` in its 10–90 % band."""
    if len(y) <= LONG_SERIES:
        ax.plot(x, y, color=color, label=label)
        return
    centres, median, low, high = binned_series(x, y)
    ax.fill_between(centres, low, high, color=color, alpha=0.2, linewidth=0)
    ax.plot(centres, median, color=color, label=label)


def behaviour_runs(labels: np.ndarray) -> list[tuple[str, int, int]]:
    """Runs ``(label, first position, last position)`` of equal, non-empty labels."""
    labels = np.asarray(labels, dtype=object)
    if labels.size == 0:
        return []
    changes = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    starts = np.concatenate([[0], changes])
    stops = np.concatenate([changes, [labels.size]]) - 1
    return [(str(labels[a]), int(a), int(b)) for a, b in zip(starts, stops) if labels[a] != ""]


def shade_behaviour(
    ax: Any, labels: np.ndarray, frame_numbers: np.ndarray, fps: Optional[float], colours: Mapping[str, Any]
) -> list[Patch]:
    """Shades each behaviour run across the axes' height; returns legend handles.

    ``labels`` (T,) and ``frame_numbers`` (T,) are per fitted frame; a run spans its frames'
    times plus one frame.
    """
    x, _ = time_axis(frame_numbers, fps)
    step = 1.0 / fps if fps else 1.0
    spans: dict[str, list[list[tuple[float, float]]]] = {}
    for label, first, last in behaviour_runs(labels):
        x0, x1 = x[first], x[last] + step
        spans.setdefault(label, []).append([(x0, 0.0), (x0, 1.0), (x1, 1.0), (x1, 0.0)])
    handles = []
    for label, rectangles in spans.items():
        # x in data units, y in axes units; autolim off so the shading never rescales the data.
        ax.add_collection(
            PolyCollection(rectangles, transform=ax.get_xaxis_transform(), facecolors=[colours[label]], alpha=0.6,
                           linewidths=0, zorder=0),
            autolim=False,
        )
        handles.append(Patch(facecolor=colours[label], alpha=0.6, label=label))
    return handles


def _visible_tick_labels(axis: Any) -> list[Any]:
    low, high = sorted(axis.get_view_interval())
    return [
        tick.label1 for tick in axis.get_major_ticks()
        if low - 1e-9 * (abs(low) + 1) <= tick.get_loc() <= high + 1e-9 * (abs(high) + 1)
        and tick.label1.get_visible() and tick.label1.get_text()
    ]


def _overlap(labels: Sequence[Any], renderer: Any, horizontal: bool) -> bool:
    spans = sorted((b.x0, b.x1) if horizontal else (b.y0, b.y1) for b in (t.get_window_extent(renderer) for t in labels))
    return any(first[1] + 1.0 > second[0] for first, second in zip(spans, spans[1:]))


def untangle_tick_labels(figure: Figure, max_rounds: int = 4) -> None:
    """Draws the figure and, where tick labels overlap, rotates categorical x labels upright,
    then shows every n-th, and asks numeric axes for fewer ticks; repeats until none overlap."""
    for _ in range(max_rounds):
        figure.canvas.draw()
        renderer = figure.canvas.get_renderer()
        changed = False
        for ax in figure.axes:
            for axis, horizontal in ((ax.xaxis, True), (ax.yaxis, False)):
                labels = _visible_tick_labels(axis)
                if len(labels) < 2 or not _overlap(labels, renderer, horizontal):
                    continue
                if isinstance(axis.get_major_locator(), FixedLocator):
                    changed = True
                    if horizontal and labels[0].get_rotation() != 90:
                        for label in axis.get_ticklabels():
                            label.set_rotation(90)
                            label.set_horizontalalignment("center")
                    else:
                        # Every other label still shown, so each round halves them.
                        shown = [label for label in axis.get_ticklabels() if label.get_visible()]
                        for label in shown[1::2]:
                            label.set_visible(False)
                elif axis.get_scale() == "linear":
                    changed = True
                    axis.set_major_locator(MaxNLocator(nbins=max(2, len(labels) // 2)))
        if not changed:
            return


def png_bytes(figure: Figure) -> bytes:
    """The figure as PNG bytes at :data:`PNG_DPI`, from the canvas as last drawn when it is
    current (drawing is the slow part of saving), else drawn afresh."""
    from PIL import Image

    with matplotlib.rc_context(STYLE):
        if figure.dpi != PNG_DPI or figure.stale:
            figure.set_dpi(PNG_DPI)
            figure.canvas.draw()
        pixels = np.asarray(figure.canvas.buffer_rgba())
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="png", dpi=(PNG_DPI, PNG_DPI))
    return buffer.getvalue()


def save_figure(figure: Figure, stem: Path, formats: Sequence[str]) -> tuple[dict[str, Path], bytes]:
    """Writes ``stem.<format>`` for each format; returns (format → path, the PNG's bytes).

    The figure's layout is frozen as drawn (its layout engine set to "none")."""
    written = {}
    png = png_bytes(figure)
    # The layout is settled (and tick labels untangled) by now: keep it, rather than have every
    # vector format redo it, which costs as much as drawing.
    figure.set_layout_engine("none")
    with matplotlib.rc_context(STYLE):
        for fmt in formats:
            path = stem.with_suffix(f".{fmt}")
            if fmt == "png":
                path.write_bytes(png)
            else:
                # No dates in SVG/PDF metadata: the same report gives the same files.
                figure.savefig(path, format=fmt, dpi=PNG_DPI, metadata={"Date": None})
            written[fmt] = path
    return written, png


def log_ticks(ax: Any, low: float, high: float) -> None:
    """Log-scale y ticks for data in [low, high] > 0: decades, or 1-2-5 steps, or 1…9 steps as
    the range narrows (linear steps within a third of a decade), labelled in plain text, 2×10⁻³
    (mathtext labels are slow to lay out); no minor ticks (many decades of them are slow too)."""
    decades = float(np.log10(high / low)) if high > low > 0 else 0.0
    if decades < 0.3:
        ax.yaxis.set_major_locator(MaxNLocator(nbins=3))
    else:
        subs = (1.0,) if decades >= 2 else (1.0, 2.0, 5.0) if decades >= 0.7 else tuple(np.arange(1.0, 10.0))
        ax.yaxis.set_major_locator(LogLocator(base=10.0, subs=subs, numticks=6))
    ax.yaxis.set_major_formatter(FuncFormatter(_power_label))
    ax.yaxis.set_minor_locator(NullLocator())


_SUPERSCRIPTS = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _power_label(value: float, _position: Any = None) -> str:
    """``2×10⁻³`` (``10⁻³`` for a power of ten) for a positive tick value; plain digits from
    0.01 to 9999."""
    if not value > 0:
        return ""
    exponent = int(np.floor(np.log10(value) + 1e-9))
    if -2 <= exponent <= 3:
        return f"{value:.4g}"
    mantissa = value / 10.0**exponent
    power = "10" + str(exponent).translate(_SUPERSCRIPTS)
    if abs(mantissa - 1.0) < 1e-6:
        return power
    return f"{mantissa:.3g}×{power}"
