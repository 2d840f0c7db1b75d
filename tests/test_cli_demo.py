"""``armo-fit demo`` runs on the built-in model and writes real pictures."""

from __future__ import annotations

import numpy as np

from armo import cli


def test_demo_writes_nontrivial_pictures(tmp_path, capsys):
    output = tmp_path / "demo"
    assert cli.main(["demo", "--output", str(output)]) == 0
    pictures = sorted(output.glob("*.png"))
    assert len(pictures) >= 1
    import matplotlib.image

    for path in pictures:
        assert path.stat().st_size > 10_000, path.name
        image = matplotlib.image.imread(path)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
        rgb = image[..., :3].astype(float)
        assert rgb.std() > 0.02, f"{path.name} is blank"
        # more than background: a sizeable share of pixels differs from the most common colour
        flat = rgb.reshape(-1, 3)
        colours, counts = np.unique(np.round(flat, 2), axis=0, return_counts=True)
        background = colours[np.argmax(counts)]
        assert np.mean(np.any(np.abs(flat - background) > 0.05, axis=1)) > 0.02, f"{path.name} is nearly empty"
    assert "posed" in capsys.readouterr().out


def test_demo_with_a_missing_model_fails_cleanly(tmp_path, capsys):
    code = cli.main(["demo", "--output", str(tmp_path), "--model", str(tmp_path / "missing.glb")])
    assert code == 2
    assert "missing.glb" in capsys.readouterr().err
