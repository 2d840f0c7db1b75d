"""Renders the pictures of the default mouse in docs/images through armo's own API.

Run: python docs/render_model_pictures.py   (needs armo installed, with matplotlib)
"""

from __future__ import annotations

from pathlib import Path

import armo
from armo.plots import render_views
from armo.poses import example_poses

OUTPUT = Path(__file__).resolve().parent / "images"
FILE_NAMES = {"rest": "rest", "stride": "stride", "head turn, tail sway": "turn", "rear, forepaws up": "rear"}


def main() -> None:
    OUTPUT.mkdir(exist_ok=True)
    model = armo.BodyModel.load()
    for name, params in example_poses(model).items():
        posed = model.pose(params)
        assert posed.vertices is not None and posed.keypoints is not None
        path = OUTPUT / f"{FILE_NAMES[name]}.png"
        render_views(path, posed.vertices[0], model.faces, title=f"default mouse: {name}", keypoints=posed.keypoints[0], dpi=80)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
