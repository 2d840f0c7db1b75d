"""The report as one self-contained HTML page: :func:`render_page`.

Everything is inside the file: the style sheet is inline and every figure is a PNG embedded as a
``data:`` URI, so the page can be mailed, archived or opened offline without its folder.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence

from armo.report.fit_warnings import BONE_SCALE_TOLERANCE, FitWarning, describe_frames

__all__ = ["PageFigure", "render_page"]

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; max-width: 60em; margin: 2em auto;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.8em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
td.number { text-align: right; font-variant-numeric: tabular-nums; }
tr.flag td { background: #fff3cd; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; height: auto; }
figcaption { font-size: 0.9em; color: #444; }
.none { color: #666; font-style: italic; }
"""


@dataclass(frozen=True)
class PageFigure:
    """A figure on the page: its title, caption, PNG bytes and printed width (inches)."""

    name: str
    title: str
    caption: str
    png: bytes
    width_in: float


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _number(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        if value != value:  # NaN
            return "–"
        return f"{value:.{digits}g}" if abs(value) < 1e5 else f"{value:.3e}"
    return str(value)


def _table(header: Optional[Sequence[str]], rows: Sequence[Sequence[Any]], flags: Optional[Sequence[bool]] = None) -> str:
    head = "<thead><tr>" + "".join(f"<th>{_e(h)}</th>" for h in header) + "</tr></thead>" if header else ""
    body = []
    for i, row in enumerate(rows):
        cells = "".join(
            f'<td class="number">{_e(_number(c))}</td>' if isinstance(c, (int, float)) or c is None else f"<td>{_e(c)}</td>"
            for c in row
        )
        flag = ' class="flag"' if flags is not None and flags[i] else ""
        body.append(f"<tr{flag}>{cells}</tr>")
    return f"<table>{head}<tbody>{''.join(body)}</tbody></table>"


def _session_section(numbers: Mapping[str, Any], sources: Mapping[str, str]) -> str:
    frames = numbers["frames"]
    rows = [(k, v) for k, v in sources.items() if v]
    rows += [
        ("frames fitted", frames["fitted"]),
        ("frames finished", frames["finished"]),
        ("recording frames", f"{frames['first_frame']} – {frames['last_frame']}"),
        ("frames per second", frames["fps"] if frames["fps"] else "unknown"),
        ("duration (s)", frames["duration_s"]),
        (f"cameras ({len(numbers['cameras'])})", ", ".join(numbers["cameras"])),
        (f"keypoints ({len(numbers['keypoints'])})", ", ".join(numbers["keypoints"])),
    ]
    return "<h2>Session</h2>" + _table(None, rows)


def _shape_section(numbers: Mapping[str, Any]) -> str:
    shape = numbers["shape"]
    rows, flags = [], []
    for group, entry in shape["bone_scales"].items():
        rows.append((group, ", ".join(entry["joints"]), entry["value"], entry["min"], entry["max"]))
        flags.append(not entry["min"] + BONE_SCALE_TOLERANCE < entry["value"] < entry["max"] - BONE_SCALE_TOLERANCE)
    text = f"<h2>Shape</h2><p>Overall scale σ = {_e(_number(shape['scale'], 4))}. Bone-length scales α per group "
    text += "(highlighted: at a bound):</p>"
    return text + _table(("group", "joints", "α", "α min", "α max"), rows, flags)


def _timing_section(numbers: Mapping[str, Any]) -> str:
    seconds = numbers.get("stage_seconds")
    if not seconds:
        return ('<h2>Timings</h2><p class="none">Stage timings are read from a results store given by its path; these '
                "results were given as an object.</p>")
    return "<h2>Timings</h2>" + _table(("stage", "seconds"), [(k, v) for k, v in seconds.items()])


def _accuracy_section(numbers: Mapping[str, Any]) -> str:
    rows = []
    if "reprojection_px" in numbers:
        entry = numbers["reprojection_px"]["all"]
        rows.append(("reprojection error of the mesh keypoints (px)", entry["median"], entry["p90"], entry["n"]))
        entry = numbers["triangulated_to_mesh_mm"]["all"]
        rows.append(("triangulated to mesh keypoint (mm)", entry["median"], entry["p90"], entry["n"]))
    for label, entry in numbers.get("cloud_to_mesh_mm", {}).items():
        rows.append((f"cloud point to mesh, {label} (mm)", entry["median"], entry["p90"], entry["n"]))
    entry = numbers["keypoint_loss_px2_per_frame"]
    rows.append(("keypoint loss per frame (px², unweighted)", entry["median"], entry["p90"], entry["n"]))
    text = "<h2>Accuracy</h2>" + _table(("quantity", "median", "90th percentile", "n"), rows)
    if "reprojection_px" in numbers:
        per_camera = numbers["reprojection_px"]["per_camera"]
        text += "<p>Reprojection error per camera (px):</p>"
        text += _table(("camera", "median", "90th percentile", "n"), [(k, v["median"], v["p90"], v["n"]) for k, v in per_camera.items()])
        per_keypoint = numbers["reprojection_px"]["per_keypoint"]
        triangulated = numbers["triangulated_to_mesh_mm"]["per_keypoint"]
        text += "<p>Per keypoint:</p>"
        text += _table(
            ("keypoint", "reprojection median (px)", "reprojection p90 (px)", "triangulated–mesh median (mm)", "triangulated–mesh p90 (mm)"),
            [(k, v["median"], v["p90"], triangulated[k]["median"], triangulated[k]["p90"]) for k, v in per_keypoint.items()],
        )
    if "posture_pca" in numbers:
        pca = numbers["posture_pca"]
        shares = ", ".join(f"{100 * v:.1f} %" for v in pca["explained_variance_ratio"][:4])
        text += (f"<p>Posture PCA (joints in the root's frame, tail left out): the first components explain {_e(shares)}; "
                 f"{pca['components_for_90_percent']} components explain 90 % of the variance, "
                 f"{pca['components_for_95_percent']} explain 95 %.</p>")
    return text


def _warnings_section(warnings: Sequence[FitWarning]) -> str:
    if not warnings:
        return '<h2>Warnings</h2><p class="none">No warnings.</p>'
    rows = [(w.kind, w.message, describe_frames(w.frames)) for w in warnings]
    return f"<h2>Warnings ({len(warnings)})</h2>" + _table(("kind", "what", "recording frames"), rows)


def _figure(figure: PageFigure) -> str:
    data = base64.b64encode(figure.png).decode("ascii")
    return (
        f'<figure id="{_e(figure.name)}"><h3>{_e(figure.title)}</h3>'
        f'<img src="data:image/png;base64,{data}" alt="{_e(figure.title)}" style="width: {figure.width_in:.2f}in">'
        f"<figcaption>{_e(figure.caption)}</figcaption></figure>"
    )


def render_page(
    title: str,
    numbers: Mapping[str, Any],
    figures: Sequence[PageFigure],
    warnings: Sequence[FitWarning],
    notes: Sequence[str],
    sources: Mapping[str, str],
) -> str:
    """The HTML text of the report page.

    Args:
        title: the page's heading.
        numbers: from :func:`armo.report.summary.summary_numbers`.
        figures: in page order.
        warnings, notes: findings, and what was sampled or left out.
        sources: label → text rows at the top of the session table (store, session file, ...).
    """
    notes_html = "".join(f"<li>{_e(n)}</li>" for n in notes)
    body = [
        f"<h1>{_e(title)}</h1>",
        _session_section(numbers, sources),
        _shape_section(numbers),
        _timing_section(numbers),
        _accuracy_section(numbers),
        _warnings_section(warnings),
        f"<h2>Notes</h2><ul>{notes_html}</ul>" if notes else "",
        "<h2>Figures</h2>",
        *(_figure(f) for f in figures),
    ]
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )
