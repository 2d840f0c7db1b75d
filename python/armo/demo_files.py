"""The demo's synthetic session written as a lab would have it: a ``calibration.toml``, one
DeepLabCut CSV of detections per camera (with the tool's own body-part names and a keypoint
map onto the model), the clouds and a ``session.toml``, so that ``armo-fit demo`` takes the
same path as ``armo-fit fit`` on a lab's files."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from armo.synth.session import SyntheticSession

__all__ = ["write_session_files", "write_variant", "TOOL_NAMES"]

#: Body parts whose DeepLabCut names differ from the model's keypoints (the map says so).
TOOL_NAMES = {"nose": "snout", "tail_base": "tailbase", "tail_tip": "tailtip"}


def _write_deeplabcut_csv(path: Path, keypoints: np.ndarray, names: list[str]) -> None:
    """A DeepLabCut predictions table: scorer / bodyparts / coords (x, y, likelihood) headers."""
    import pandas as pd

    columns = pd.MultiIndex.from_tuples(
        [("armo-synth", name, coord) for name in names for coord in ("x", "y", "likelihood")],
        names=["scorer", "bodyparts", "coords"],
    )
    table = pd.DataFrame(keypoints.reshape(len(keypoints), -1), columns=columns)
    table.to_csv(path)


def _write_behaviour_csv(path: Path, session: "SyntheticSession") -> None:
    """The synthetic behaviour per frame (``frame``, ``behaviour``), as ``armo-fit report
    --behaviour`` reads it: what a lab's own annotation of bouts would give."""
    from armo.synth import BEHAVIOURS

    behaviour = getattr(session, "behaviour", None)
    if behaviour is None:
        return
    lines = ["frame,behaviour"] + [f"{t},{BEHAVIOURS[int(b)]}" for t, b in enumerate(behaviour)]
    path.write_text("\n".join(lines) + "\n")


def write_variant(session_path: Path, name: str, *, output: str, fit_changes: dict) -> Path:
    """A copy of a session file with another results store and some fit settings changed (the
    demo's fit without the point-cloud term); returns its path, beside the original."""
    import tomllib

    import tomli_w

    table = tomllib.loads(session_path.read_text())
    table["output"] = output
    table["fit"] = {**table.get("fit", {}), **fit_changes}
    path = session_path.parent / f"{name}.toml"
    path.write_text(f"# {name}: {session_path.name} with {fit_changes}\n" + tomli_w.dumps(table))
    return path


def write_session_files(folder: Path, session: "SyntheticSession", *, fit_table: dict) -> Path:
    """Writes the session's files into ``folder``; returns the path of its ``session.toml``."""
    import tomli_w

    from armo.point_clouds.cloud_file import write_clouds

    folder.mkdir(parents=True, exist_ok=True)
    session.cameras.save(folder / "calibration.toml")
    names = [TOOL_NAMES.get(n, n) for n in session.model.keypoint_names]
    files = {}
    for c, camera in enumerate(session.cameras):
        name = f"{camera.name}DLC_synthetic.csv"
        kp = session.keypoints[:, c].copy()
        kp[np.isnan(kp[..., 0]) | np.isnan(kp[..., 1]), :2] = np.nan
        _write_deeplabcut_csv(folder / name, kp, names)
        files[camera.name] = name
    write_clouds(folder / "clouds.h5", session.points, np.arange(len(session.points)), source="armo.synth")
    keymap = {"keypoints": {TOOL_NAMES.get(n, n): n for n in session.model.keypoint_names}}
    (folder / "keypoint_map.toml").write_text(tomli_w.dumps(keymap))
    table = {
        "calibration": "calibration.toml",
        "output": "results.h5",
        "fps": float(session.fps),
        "model": {"keypoint_map": "keypoint_map.toml"},
        "keypoints": {"files": files},
        "point_clouds": {"file": "clouds.h5"},
        "fit": fit_table,
    }
    _write_behaviour_csv(folder / "behaviour.csv", session)
    path = folder / "session.toml"
    path.write_text("# The demo's synthetic session; re-run with: armo-fit fit " + str(path) + "\n" + tomli_w.dumps(table))
    return path
