"""FitOptions.solver, the projected gradient norm of the loss histories (native, stored, in
:class:`armo.convergence.PhaseConvergence`) and convergence under each solver."""

from __future__ import annotations

import json
import shutil
import warnings
from dataclasses import asdict

import h5py
import numpy as np
import pytest

import armo
import armo.synth
from armo import _native
from armo.convergence import convergence_of, warn_about_fit
from armo.errors import FitConvergenceWarning
from armo.fitting import HISTORY_COLUMNS, LossHistory
from armo.report.fit_warnings import stall_warnings

#: A tiny fit: 12 frames, one pose batch, a few iterations per phase (well under a second).
TINY = armo.FitOptions(shape_frames=6, shape_iterations=(4, 5), pose_iterations=(3, 4), batch_size=12, n_threads=2)
TERMS = ("keypoints", "point_cloud", "rotvec_bounds", "rest_pose", "temporal", "bone_scale_bounds")


@pytest.fixture(scope="module")
def session(model):
    return armo.synth.make_session(n_frames=12, seed=2, model=model)


@pytest.fixture(scope="module")
def tiny_store(model, session, tmp_path_factory):
    from armo.results import ArrayObservations, fit_to_store

    path = tmp_path_factory.mktemp("store") / "results.h5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitConvergenceWarning)
        fit_to_store(model, session.cameras, ArrayObservations(session.keypoints, session.points), path, options=TINY)
    return path


# ------------------------------------------------------------------------------------------ options
@pytest.mark.parametrize("field", ["solver", "shape_solver"])
@pytest.mark.parametrize("value", ["bogus", "Adam", None, 1])
def test_an_unknown_solver_is_refused_naming_the_field_and_the_choices(field, value) -> None:
    with pytest.raises(armo.InvalidValueError, match=rf'FitOptions.{field} = .*; it must be "adam" or "lm"'):
        armo.FitOptions(**{field: value})


def test_the_solver_defaults_to_adam_and_reaches_the_native_options() -> None:
    assert armo.FitOptions().solver == "adam"
    assert armo.FitOptions(solver="lm")._native()["solver"] == "lm"
    assert armo.FitOptions().shape_solver == "adam"
    assert armo.FitOptions(shape_solver="lm")._native()["shape_solver"] == "lm"
    assert TINY.replace(solver="lm").solver == "lm"


@pytest.mark.parametrize("field", ["solver", "shape_solver"])
def test_the_native_options_refuse_an_unknown_solver(model, session, field) -> None:
    native = TINY.for_model(model)._native()
    native[field] = "bogus"
    with pytest.raises(ValueError, match=f"^{field} is"):
        _native.initial_frame_roots(model._native, session.cameras._arrays(), np.ascontiguousarray(session.keypoints), native)


# ---------------------------------------------------------------------------------- gradient norms
def test_native_histories_have_ten_columns_and_one_gradient_norm_per_iteration(model, session, monkeypatch) -> None:
    raw_histories = []
    native_fit = _native.fit

    def spy(*args):
        raw = native_fit(*args)
        raw_histories.extend(raw["history"])
        return raw

    monkeypatch.setattr(_native, "fit", spy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitConvergenceWarning)
        result = armo.fit(model, session.cameras, keypoints=session.keypoints, points=session.points, options=TINY)
    assert len(raw_histories) == len(result.history) > 0
    assert len(HISTORY_COLUMNS) == 10 and HISTORY_COLUMNS[7:] == ("gradient_norm", "descent_left", "stalled_frames")
    for raw, h in zip(raw_histories, result.history):
        assert raw["values"].shape == (len(h.total), 10)
        # Adam's records carry no verdict.
        assert np.all(np.isnan(h.descent_left)) and np.all(h.stalled_frames == 0)
        assert set(h.terms) == set(TERMS), "terms are the six term means only"
        assert h.gradient_norm.shape == h.total.shape
        assert np.all(np.isfinite(h.gradient_norm)) and np.all(h.gradient_norm >= 0)
        np.testing.assert_array_equal(h.gradient_norm, raw["values"][:, 7])
    for c, h in zip(result.convergence, result.history):
        assert c.gradient_norm == h.gradient_norm[-1]


def test_a_history_built_without_gradient_norms_holds_nan() -> None:
    h = LossHistory("pose", 0, 1, np.array([3.0, 2.0, 1.0]), {})
    assert h.gradient_norm.shape == (3,) and np.all(np.isnan(h.gradient_norm))


def test_a_fresh_store_names_and_holds_the_gradient_norm(tiny_store) -> None:
    with h5py.File(tiny_store, "r") as f:
        assert tuple(json.loads(f.attrs["history_columns"])) == HISTORY_COLUMNS
        assert f["pose/history"].shape[-1] == len(HISTORY_COLUMNS) == 10
    results = armo.load_results(tiny_store)
    assert results.options["solver"] == "adam"
    for h in results.history:
        assert np.all(np.isfinite(h.gradient_norm)) and np.all(h.gradient_norm >= 0)


def test_a_store_written_with_seven_history_columns_still_reads(tiny_store, tmp_path) -> None:
    """A store from before ``gradient_norm`` and ``FitOptions.solver``: 7 history columns and
    options without a solver."""
    old = tmp_path / "old.h5"
    shutil.copy(tiny_store, old)
    with h5py.File(old, "r+") as f:
        for name in ("shape/history", "pose/history"):
            values = f[name][...]
            del f[name]
            f.create_dataset(name, data=values[..., :7])
        f.attrs["history_columns"] = json.dumps(list(HISTORY_COLUMNS[:7]))
        options = json.loads(bytes(f["options/json"][()]).decode())
        del options["solver"], options["shape_solver"], options["bone_scale_prior_weight"]
        del f["options/json"]
        f.create_dataset("options/json", data=np.frombuffer(json.dumps(options).encode(), np.uint8))
    new, results = armo.load_results(tiny_store), armo.load_results(old)
    assert results.options["solver"] == results.options["shape_solver"] == "adam"
    assert results.options["bone_scale_prior_weight"] == 0.0, "older stores were fitted without the prior"
    assert [(h.stage, h.batch, h.phase) for h in results.history] == [(h.stage, h.batch, h.phase) for h in new.history]
    for got, want in zip(results.history, new.history):
        np.testing.assert_array_equal(got.total, want.total)
        for name in TERMS:
            np.testing.assert_array_equal(got.terms[name], want.terms[name])
        assert got.gradient_norm.shape == got.total.shape and np.all(np.isnan(got.gradient_norm))
    convergence = convergence_of(results.history, results.options)
    assert len(convergence) == len(results.history) and all(np.isnan(c.gradient_norm) for c in convergence)


# -------------------------------------------------------------------------------------- convergence
def _flat_history(stage: str, phase: int, n: int) -> LossHistory:
    """``n`` iterations whose loss no longer falls (Adam's rule calls that settled at any n)."""
    total = np.full(n, 5.0)
    return LossHistory(stage, 0, phase, total, {}, np.linspace(1.0, 0.25, n))


def test_with_lm_a_phase_converged_iff_it_stopped_before_its_cap() -> None:
    options = asdict(armo.FitOptions(solver="lm", shape_iterations=(6, 6), pose_iterations=(5, 8),
                                     early_stop_window=2, nearest_refresh_every=1))
    history = [_flat_history("pose", 1, 4), _flat_history("pose", 2, 8), _flat_history("shape", 1, 6),
               _flat_history("shape", 2, 5)]
    below, at_cap, shape_at_cap, shape_below = convergence_of(history, options)
    assert below.converged and below.iterations == 4 and below.cap == 5
    assert not at_cap.converged and at_cap.iterations == at_cap.cap == 8
    assert shape_at_cap.converged, "the shape stage runs Adam: a settled loss at the cap has converged"
    # With LM in the shape stage too, only stopping before the cap says a shape phase converged.
    _, _, shape_at_cap, shape_below = convergence_of(history, {**options, "shape_solver": "lm"})
    assert not shape_at_cap.converged and shape_below.converged
    assert at_cap.gradient_norm == 0.25
    # The same histories under Adam (and options from before the solver): settled at the cap is converged.
    options.pop("solver")
    assert all(c.converged for c in convergence_of(history, options))
    assert all(c.converged for c in convergence_of(history, {**options, "solver": "adam"}))


def test_an_lm_phase_that_stalled_in_some_frames_has_not_converged_and_warns_naming_its_batch(model) -> None:
    options = asdict(armo.FitOptions(solver="lm", pose_iterations=(5, 8), early_stop_window=2, nearest_refresh_every=1))
    n = 6  # below the cap of 8
    stalled = np.zeros(n)
    stalled[-1] = 3  # three of the batch's frames stalled, said on the last record
    descent = np.full(n, np.nan)
    descent[-1] = 0.7
    history = [
        LossHistory("pose", 0, 2, np.full(n, 5.0), {}, np.full(n, 0.5), descent, stalled, np.array([1, 4, 11])),
        LossHistory("pose", 1, 2, np.full(n, 5.0), {}, np.full(n, 0.5), np.zeros(n), np.zeros(n), np.zeros(0, np.int64)),
    ]
    first, second = convergence_of(history, options)
    assert not first.converged and first.stalled_frames == 3 and first.descent_left == 0.7
    assert second.converged and second.stalled_frames == 0
    j = model.n_joints
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = warn_about_fit(model, history, options, bone_scales=np.ones(j), rotvecs=np.zeros((20, j, 3)),
                               batches=[(0, 10, 0, 12), (10, 20, 8, 20)], shape_frames=[0, 5], frame_indices=np.arange(100, 120))
    stalls = [f for f in found if f.kind == "stall"]
    assert len(stalls) == 1, [f.kind for f in found]
    assert "3 of 12 frames" in stalls[0].message and "phase 2" in stalls[0].message
    np.testing.assert_array_equal(stalls[0].frames, [101, 104, 111])  # the stalled positions of batch 0's range 0..12
    # Without the positions (a store from before them), the batch's frames are named.
    unknown = [LossHistory("pose", 0, 2, np.full(n, 5.0), {}, np.full(n, 0.5), descent, stalled)]
    (stall,) = stall_warnings(unknown, batches=[(0, 10, 0, 12)], shape_frames=[0], frame_indices=np.arange(100, 120))
    np.testing.assert_array_equal(stall.frames, np.arange(100, 112))
    assert not [f for f in found if f.kind == "iteration_cap"], "a stall below the cap is not a cap"
    assert any("stopped short of an optimum" in str(w.message) for w in caught)


def _falling_history(stage: str, batch: int, phase: int, n: int) -> LossHistory:
    """``n`` iterations whose loss still falls fast (Adam's rule never calls that settled)."""
    return LossHistory(stage, batch, phase, np.geomspace(100.0, 50.0, n), {}, np.full(n, 0.5))


def test_pose_phase_1_at_its_cap_warns_only_where_phase_2_did_not_settle_either(model) -> None:
    # Pose phase 1 (γ and the root) is phase 2's warm start: a batch whose phase 2 settled is
    # not under-fitted, however phase 1 ended. Shape phase 1 fits σ, which phase 2 does not move.
    options = asdict(armo.FitOptions(shape_iterations=(5, 8), pose_iterations=(5, 8), early_stop_window=2,
                                     nearest_refresh_every=1))
    history = [
        _falling_history("shape", 0, 1, 5), _flat_history("shape", 2, 4),
        _falling_history("pose", 0, 1, 5), _flat_history("pose", 2, 4),  # batch 0: phase 2 settled
        _falling_history("pose", 1, 1, 5), _falling_history("pose", 1, 2, 8),  # batch 1: both at their caps
    ]
    phases = {(c.stage, c.batch, c.phase): c for c in convergence_of(history, options)}
    assert not phases["pose", 0, 1].converged, "the report still says phase 1 ran to its cap"
    assert phases["pose", 0, 2].converged and not phases["pose", 1, 2].converged
    j = model.n_joints
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = warn_about_fit(model, history, options, bone_scales=np.ones(j), rotvecs=np.zeros((20, j, 3)),
                               batches=[(0, 10, 0, 12), (10, 20, 8, 20)], shape_frames=[0, 5], frame_indices=np.arange(100, 120))
    capped = {f.message.split(":")[0]: f for f in found if f.kind == "iteration_cap"}
    assert set(capped) == {"shape stage, phase 1", "pose stage, phase 1", "pose stage, phase 2"}, list(capped)
    for phase in (1, 2):  # batch 1 alone: 1 of 2 batches, its core frames
        assert "1 of 2 batch(es)" in capped[f"pose stage, phase {phase}"].message
        np.testing.assert_array_equal(capped[f"pose stage, phase {phase}"].frames, np.arange(110, 120))
    assert sum("iteration cap" in str(w.message) for w in caught) == 3
    # Batch 1's phase 2 settles too: no pose warning is left, the shape stage's stays.
    history[5] = LossHistory("pose", 1, 2, np.full(4, 5.0), {}, np.full(4, 0.5))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitConvergenceWarning)
        found = warn_about_fit(model, history, options, bone_scales=np.ones(j), rotvecs=np.zeros((20, j, 3)),
                               batches=[(0, 10, 0, 12), (10, 20, 8, 20)], shape_frames=[0, 5], frame_indices=np.arange(100, 120))
    assert [f.message.split(":")[0] for f in found if f.kind == "iteration_cap"] == ["shape stage, phase 1"]


def test_histories_from_before_the_verdict_read_as_unknown() -> None:
    values = np.arange(24.0).reshape(3, 8)
    h = LossHistory.from_columns("pose", 0, 1, values, HISTORY_COLUMNS[:8])
    assert np.all(np.isnan(h.descent_left)) and np.all(np.isnan(h.stalled_frames))
    (c,) = convergence_of([h], asdict(armo.FitOptions(solver="lm", pose_iterations=(5, 8))))
    assert c.stalled_frames == 0 and c.converged


def test_a_store_with_eight_history_columns_takes_new_histories_in_its_own_columns(tiny_store, tmp_path) -> None:
    """Resuming a store from before the verdict: its (8-column) histories take the native
    histories' columns of those names, and it reads back with the verdict unknown."""
    from armo.results.store import _write_history

    old = tmp_path / "old8.h5"
    shutil.copy(tiny_store, old)
    with h5py.File(old, "r+") as f:
        values = f["pose/history"][...]
        del f["pose/history"]
        f.create_dataset("pose/history", data=np.full(values[..., :8].shape, np.nan))
        f.attrs["history_columns"] = json.dumps(list(HISTORY_COLUMNS[:8]))
        rows = np.arange(3 * 10, dtype=np.float64).reshape(3, 10)
        _write_history(f["pose/history"], f["pose/history_lengths"], [{"phase": 2, "values": rows}], lambda h, i: (0, 1))
        np.testing.assert_array_equal(f["pose/history"][0, 1, :3], rows[:, :8])
        assert f["pose/history_lengths"][0, 1] == 3
