"""``armo-fit demo`` writes a synthetic session as a lab's files, fits it with ``armo-fit fit``
and writes real pictures; the command line's steps, exit codes and errors."""

from __future__ import annotations

import re

import numpy as np
import pytest

import armo
from armo import cli


def _assert_not_blank(path) -> None:
    import matplotlib.image

    assert path.stat().st_size > 10_000, path.name
    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    rgb = image[..., :3].astype(float)
    # More than background: a sizeable share of pixels differs from the most common colour.
    flat = rgb.reshape(-1, 3)
    colours, counts = np.unique(np.round(flat, 2), axis=0, return_counts=True)
    background = colours[np.argmax(counts)]
    assert np.mean(np.any(np.abs(flat - background) > 0.05, axis=1)) > 0.02, f"{path.name} is nearly empty"


def test_demo_fits_a_synthetic_session_reports_accuracy_and_writes_pictures(tmp_path, capsys):
    output = tmp_path / "demo"
    assert cli.main(["demo", "--output", str(output), "--frames", "30", "--threads", "2", "--image-frames", "4"]) == 0
    out = capsys.readouterr().out
    names = {p.name for p in output.glob("*.png")}
    assert {"fit_vs_truth.png", "loss_history.png", "model_pose_0.png"} <= names, names
    for name in names:
        _assert_not_blank(output / name)
    # The printed accuracy is a real number and a plausible one for a 30-frame fit.
    joint_error_mm = float(re.search(r"joints \(non-tail\): mean ([0-9.]+) mm", out).group(1))
    assert 0.0 < joint_error_mm < 5.0, out
    assert re.search(r"[0-9.]+ frames/s", out), out
    # The session a lab would have, and a results store that armo.load_results reads.
    assert {"calibration.toml", "session.toml", "clouds.h5", "keypoint_map.toml", "results.h5"} <= {p.name for p in output.iterdir()}
    assert len(list(output.glob("*DLC_synthetic.csv"))) == 8
    results = armo.load_results(output / "results.h5")
    assert results.complete and results.params().rotvecs.shape == (30, 30, 3) and results.joints().shape == (30, 30, 3)
    # The report (with the fit without the point-cloud term beside it) and the overlays.
    page = (output / "report" / "report.html").read_text()
    assert "data:image/png;base64," in page and "without" in page.lower()
    assert (output / "results_keypoints_only.h5").is_file() and (output / "behaviour.csv").is_file()
    assert re.search(r"without the point-cloud term: mean [0-9.]+ mm", out), out
    _assert_not_blank(output / "overlays.png")
    import av

    with av.open(str(next(output.glob("overlay_*.mp4")))) as video:
        assert sum(1 for _ in video.decode(video=0)) == 30
    # The last stage: rendered infrared frames -> the default detector -> clouds -> fit, beside
    # the fit of the synthetic detections of the same frames.
    found = re.search(r"joints \(non-tail\): mean ([0-9.]+) mm from images, ([0-9.]+) mm from the synthetic detections", out)
    assert found, out
    from_images, from_detections = (float(v) for v in found.groups())
    assert 0.0 < from_detections < 5.0 and 0.0 < from_images < 10.0, out
    # Re-running `armo-fit fit` on the demo's session resumes the finished store: same bits.
    before = results.joints()
    assert cli.main(["fit", str(output / "session.toml"), "--no-progress"]) == 0
    assert np.array_equal(armo.load_results(output / "results.h5").joints(), before)


@pytest.mark.parametrize("argv", [["demo", "--frames", "0"], ["demo", "--threads", "0"]])
def test_demo_with_bad_arguments_fails_cleanly(tmp_path, capsys, argv):
    code = cli.main(argv + ["--output", str(tmp_path)])
    assert code == 2
    assert "error" in capsys.readouterr().err
