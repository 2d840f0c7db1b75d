"""Session files (session.toml) and `armo-fit fit / export`: validation naming the key and the
file, a lab's files read through the importers, --frames, exit codes, nothing stored lost."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import armo
from armo import cli
from armo.demo_files import write_session_files
from armo.session import SessionError
from armo.synth import make_session

FIT = {"shape_frames": 8, "shape_iterations": [15, 20], "pose_iterations": [8, 15], "batch_size": 10, "batch_overlap": 2}


@pytest.fixture(scope="module")
def synthetic(model):
    return make_session(n_frames=24, seed=5, model=model)


@pytest.fixture(scope="module")
def session_folder(synthetic, tmp_path_factory) -> Path:
    return write_session_files(tmp_path_factory.mktemp("lab"), synthetic, fit_table=FIT).parent


@pytest.fixture
def lab(session_folder, tmp_path) -> Path:
    """A fresh copy of the lab's files per test."""
    folder = tmp_path / "lab"
    shutil.copytree(session_folder, folder)
    return folder


def _edit(folder: Path, old: str, new: str) -> Path:
    path = folder / "session.toml"
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new))
    return path


def test_session_fit_reads_the_lab_files_and_equals_armo_fit_on_the_arrays(lab, synthetic, model) -> None:
    session = armo.Session.load(lab / "session.toml")
    results = session.fit(n_threads=2)
    # A keypoint map means a lab's keypoints: the session places them from the data.
    assert results.options["place_keypoints"] is True
    expected = armo.fit(model, synthetic.cameras, keypoints=synthetic.keypoints, points=synthetic.points,
                        options=session.options.replace(n_threads=2, place_keypoints=True))
    # The DeepLabCut tables (through the keypoint map) and the cloud file give the same numbers.
    assert results.params() == expected.params
    assert np.array_equal(results.joints(), expected.joints)
    assert np.array_equal(results.model.keypoint_offsets_m, expected.keypoint_offsets)
    assert np.abs(expected.keypoint_offsets).max() > 0
    assert results.fps == synthetic.fps
    assert results.metadata["session"] == str(lab / "session.toml")
    assert "file_sha256.keypoints." in results.metadata["inputs"]


def test_frames_option_fits_a_part_by_recording_frame_number(lab) -> None:
    assert cli.main(["fit", str(lab / "session.toml"), "--frames", "4:16", "--output", str(lab / "part.h5"), "--no-progress"]) == 0
    part = armo.load_results(lab / "part.h5")
    assert list(part.frame_indices) == list(range(4, 16)) and part.complete


def test_solver_flags_override_the_sessions_fit_solvers(lab, monkeypatch) -> None:
    from types import SimpleNamespace

    seen = []

    def fit(self, **kwargs):
        seen.append((self.options.solver, self.options.shape_solver))
        return SimpleNamespace(n_frames=0)

    monkeypatch.setattr(armo.Session, "fit", fit)
    path = _edit(lab, 'batch_size = 10', 'batch_size = 10\nsolver = "lm"\nshape_solver = "lm"')
    assert cli.main(["fit", str(path), "--no-progress"]) == 0
    assert cli.main(["fit", str(path), "--no-progress", "--solver", "adam"]) == 0
    assert cli.main(["fit", str(path), "--no-progress", "--shape-solver", "adam"]) == 0
    assert seen == [("lm", "lm"), ("adam", "lm"), ("lm", "adam")]


@pytest.mark.parametrize(
    "old, new, message",
    [
        ('output = "results.h5"', 'output = "results.h5"\ncolour = "blue"', r"\(top level\): unknown key\(s\) \['colour'\]"),
        ('batch_size = 10', 'batch_size = "ten"', r"fit.batch_size: expected int"),
        ('batch_size = 10', 'batch_sise = 10', r"fit: unknown key\(s\) \['batch_sise'\]"),
        ('batch_size = 10', 'batch_size = 10\nsolver = "newton"', r'fit: FitOptions.solver = .newton.; it must be "adam" or "lm"'),
        ('file = "clouds.h5"', 'file = "nowhere.h5"', r"point_clouds.file: 'nowhere.h5' does not exist"),
        ('fps = 60.0', 'fps = -1.0', r"fps: must be a positive number"),
        ('[keypoints.files]', '[keypoints]\nalign = "sideways"\n[keypoints.files]', r"keypoints.align: must be exact"),
    ],
)
def test_a_wrong_session_file_is_an_error_naming_the_key_and_the_file(lab, old, new, message) -> None:
    path = _edit(lab, old, new)
    with pytest.raises(SessionError, match=message) as error:
        armo.Session.load(path)
    assert str(path) in str(error.value)
    assert cli.main(["fit", str(path), "--no-progress"]) == 2


def test_a_camera_missing_from_the_calibration_is_an_error_listing_its_cameras(lab, synthetic) -> None:
    name = synthetic.cameras.names[0]
    path = _edit(lab, f"{name} =", "nonexistent_camera =")
    with pytest.raises(SessionError, match=r"camera\(s\) \['nonexistent_camera'\].*its cameras are"):
        armo.Session.load(path).fit()


def test_truncated_and_mismatched_keypoint_files_are_errors_naming_the_file(lab, synthetic, capsys) -> None:
    table = lab / f"{synthetic.cameras.names[1]}DLC_synthetic.csv"
    lines = table.read_text().splitlines()
    table.write_text("\n".join(lines[:-5]) + "\n")  # five frames fewer than the other cameras
    assert cli.main(["fit", str(lab / "session.toml"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "frame" in err and "DLC_synthetic.csv" in err, err
    table.write_bytes(table.read_bytes()[: len(table.read_bytes()) // 2])  # cut mid-row
    assert cli.main(["fit", str(lab / "session.toml"), "--no-progress"]) == 2
    assert table.name in capsys.readouterr().err


def test_an_unwritable_output_is_exit_2_and_a_finished_store_is_never_lost(lab, capsys) -> None:
    assert cli.main(["fit", str(lab / "session.toml"), "--no-progress"]) == 0
    store = lab / "results.h5"
    stored = store.read_bytes()
    (lab / "blocker").write_text("a file, not a folder")
    assert cli.main(["fit", str(lab / "session.toml"), "--output", str(lab / "blocker" / "r.h5"), "--no-progress"]) == 2
    assert "cannot create the results store" in capsys.readouterr().err
    # Other options and the same output: refused, and the finished store is untouched.
    _edit(lab, "batch_size = 10", "batch_size = 12")
    assert cli.main(["fit", str(lab / "session.toml"), "--no-progress"]) == 2
    assert "cannot be resumed" in capsys.readouterr().err
    assert store.read_bytes() == stored


def test_export_command_writes_each_format(lab, tmp_path) -> None:
    assert cli.main(["fit", str(lab / "session.toml"), "--no-progress"]) == 0
    store = str(lab / "results.h5")
    assert cli.main(["export", store, "--output", str(tmp_path / "joints.csv")]) == 0
    assert cli.main(["export", store, "--format", "gltf", "--output", str(tmp_path / "mouse.glb"), "--frames", "0:5"]) == 0
    assert cli.main(["export", store, "--format", "obj", "--output", str(tmp_path / "obj"), "--frames", "3:5"]) == 0
    assert sorted(p.name for p in (tmp_path / "obj").iterdir()) == ["frame_000003.obj", "frame_000004.obj"]
    rows = [line for line in (tmp_path / "joints.csv").read_text().splitlines() if not line.startswith("#")]
    assert len(rows) == 1 + 24
    assert cli.main(["export", str(tmp_path / "missing.h5"), "--output", str(tmp_path / "x.csv")]) == 2


def test_help_and_version_describe_the_commands(capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for command in ("demo", "fit", "pointcloud", "export", "calibrate", "record"):
        assert command in out
    assert "130 interrupted" in out
    with pytest.raises(SystemExit):
        cli.main(["--version"])
    assert armo.__version__ in capsys.readouterr().out



def test_a_fit_that_diverges_exits_with_status_1(lab, capsys, monkeypatch) -> None:
    """The exit-status mapping of a failed fit (the core raises FitDivergedError when the loss
    stops being finite; no small session diverges reliably, so the error is raised here)."""

    def diverge(self, **_: object) -> None:
        raise armo.FitDivergedError("the fit diverged in pose batch 0 at iteration 3: the loss is NaN")

    monkeypatch.setattr(armo.Session, "fit", diverge)
    assert cli.main(["fit", str(lab / "session.toml"), "--no-progress"]) == 1
    assert "the fit failed" in capsys.readouterr().err


def test_armo_fit_killed_and_rerun_gives_the_uninterrupted_result(lab, tmp_path) -> None:
    """The command a lab runs: `armo-fit fit session.toml`, killed (SIGKILL, SIGTERM) and run
    again until it finishes, stores the same bits as one uninterrupted run."""
    import random
    import signal
    import subprocess
    import sys
    import time

    import h5py

    reference = tmp_path / "reference.h5"
    command = [sys.executable, "-m", "armo.cli", "fit", str(lab / "session.toml"), "--no-progress", "--threads", "2"]
    started = time.perf_counter()
    assert subprocess.run(command + ["--output", str(reference)], capture_output=True).returncode == 0
    full_run_s = time.perf_counter() - started
    rng = random.Random(11)
    for attempt in range(20):
        child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if attempt < 4:
            time.sleep(rng.uniform(0.3 * full_run_s, full_run_s))
            child.send_signal(rng.choice([signal.SIGKILL, signal.SIGTERM]))
        code = child.wait(timeout=300)
        assert code in (0, 130, -signal.SIGKILL, -signal.SIGTERM), child.stderr.read() if child.stderr else ""
        if code == 0:
            break
    assert code == 0
    with h5py.File(lab / "results.h5", "r") as got, h5py.File(reference, "r") as want:
        for name in ("frames/rotvecs", "frames/joints", "frames/keypoints", "frames/losses/point_cloud", "pose/rotvecs", "shape/bone_scales"):
            assert got[name][()].tobytes() == want[name][()].tobytes(), name


def test_python_m_armo_cli_exits_130_when_the_interrupt_passed_through_exec_code(tmp_path) -> None:
    # CPython under `python -m` exits by SIGINT (status -2), whatever main returned, once a
    # KeyboardInterrupt has gone through code that exec() ran from a string, even a handled one
    # (a CI run of the test above saw it). Here the signal lands in such code, deterministically.
    import subprocess
    import sys

    (tmp_path / "interrupted_in_exec.py").write_text(
        "import sys\n"
        "from armo import cli\n"
        "def main():\n"
        "    try:\n"
        "        exec('import os, signal\\nos.kill(os.getpid(), signal.SIGINT)\\nfor _ in range(10**6): pass\\n')\n"
        "    except KeyboardInterrupt:\n"
        "        print('interrupted', file=sys.stderr)\n"
        "        return cli.EXIT_INTERRUPTED\n"
        "    return 0\n"
        "if __name__ == '__main__':\n"
        "    (cli.exit_with if sys.argv[1:] == ['exit_with'] else sys.exit)(main())\n"
    )
    run = lambda *how: subprocess.run([sys.executable, "-m", "interrupted_in_exec", *how], cwd=tmp_path,  # noqa: E731
                                      capture_output=True, text=True, timeout=120)
    plain = run()
    assert plain.stderr.strip() == "interrupted" and plain.returncode in (-2, 130)  # -2 on CPython 3.8–3.13 at least
    fixed = run("exit_with")
    assert fixed.stderr.strip() == "interrupted" and fixed.returncode == 130, fixed.stderr


def test_a_signal_that_a_reader_turns_into_its_own_error_still_reads_as_interrupted(monkeypatch, capsys) -> None:
    # pandas' C reader turns a KeyboardInterrupt raised inside its read() into a ParserError;
    # armo-fit must still exit as interrupted (130), not as bad input (2).
    import os
    import signal

    from armo import cli
    from armo.keypoint_files import KeypointFileError

    def reader_swallowing_the_interrupt(args) -> int:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):  # the handler runs between bytecodes
                pass
        except KeyboardInterrupt:
            raise KeypointFileError("lab.csv: not a readable DeepLabCut-style CSV (ParserError: Calling read(nbytes) on source failed)")
        raise AssertionError("the signal handler did not run")

    monkeypatch.setattr(cli, "_fit", reader_swallowing_the_interrupt)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    assert cli.main(["fit", "session.toml"]) == cli.EXIT_INTERRUPTED
    assert "interrupted" in capsys.readouterr().err
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before, "handlers restored"


def test_a_session_names_a_built_in_rig(lab) -> None:
    path = lab / "session.toml"
    text = path.read_text()
    assert "[model]\n" in text
    path.write_text(text.replace("[model]\n", '[model]\nrig = "freely_moving"\n'))
    session = armo.Session.load(path)
    assert session.model_rig == "freely_moving" and session.input_hashes()["model"] == "builtin:freely_moving"
    path.write_text(text.replace("[model]\n", '[model]\nrig = "rearing"\n'))
    with pytest.raises(SessionError, match=r"model.rig: is 'rearing'; the built-in rigs are \['head_fixed', 'freely_moving'\]"):
        armo.Session.load(path)
