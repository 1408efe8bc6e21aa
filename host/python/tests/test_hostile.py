"""Hostile and mistaken inputs through the Python package: shapes, dtypes,
sizes, thread counts and candidate counts at and past their limits. Each is
refused with a UsageError that names the argument, or gets the documented
decision; none may crash or abort the interpreter (a crash fails the whole
run, not one test)."""

import time
from pathlib import Path

import numpy as np
import pytest

import oodtool

ROOT = Path(__file__).resolve().parents[3]
BUNDLE = ROOT / "models/fixtures/mlp"  # obs [6], Dz = 8, Du = 2, bounds [-1, 1]
DETECTOR = ROOT / "tests/fixtures/detectors/mlp-knn"


@pytest.fixture(scope="module")
def filt():
    return oodtool.Filter.open(BUNDLE, DETECTOR)


@pytest.fixture(scope="module")
def state():
    obs = np.load(BUNDLE / "obs.npz")["obs"]
    f = oodtool.Filter.open(BUNDLE, DETECTOR)
    return f.observer().observe(obs[0], np.zeros(2)), obs


U = np.zeros(2, np.float32)


def test_candidate_sets_must_be_k_by_du(filt, state):
    z, _ = state
    with pytest.raises(oodtool.UsageError, match=r"`candidates` must have shape \[n, 2\]; it has shape \[4, 1\]"):
        filt.filter(z, U, np.zeros((4, 1)), 0.1)
    with pytest.raises(oodtool.UsageError, match=r"shape \[8\]"):
        filt.score_controls(z, np.zeros(8), 0.1)
    with pytest.raises(oodtool.UsageError, match=r"shape \[4, 4\]"):
        filt.in_avoid_set(z, np.zeros((4, 4)), 0.1)
    with pytest.raises(oodtool.UsageError, match=r"shape \[2, 2, 2\]"):
        filt.filter_batch(z[None], U[None], np.zeros((2, 2, 2)), 0.1)
    d = filt.filter(z, U, np.zeros((4, 2)), 0.1)
    assert d.candidates.shape == (4, 2)


def test_states_and_controls_must_have_the_bundles_widths(filt, state):
    z, _ = state
    cands = oodtool.Uniform(4)
    with pytest.raises(oodtool.UsageError, match=r"`z` must have shape \[8\]; it has shape \[2, 4\]"):
        filt.filter(z.reshape(2, 4), U, cands, 0.1)
    with pytest.raises(oodtool.UsageError, match=r"`u_ref` must have shape \[2\]; it has shape \[1, 2\]"):
        filt.filter(z, U[None], cands, 0.1)
    with pytest.raises(oodtool.UsageError, match=r"`z` must have shape \[n, 8\]; it has shape \[16\]"):
        filt.filter_batch(np.concatenate([z, z]), np.zeros((2, 2)), cands, 0.1)
    with pytest.raises(oodtool.UsageError, match=r"`z` must have shape \[n, 8\]; it has shape \[3, 7\]"):
        filt.filter_batch(np.zeros((3, 7)), np.zeros((3, 2)), cands, 0.1)
    with pytest.raises(oodtool.UsageError, match=r"`z` holds 2 states and `u_ref` 3 controls"):
        filt.filter_batch(np.stack([z, z]), np.zeros((3, 2)), cands, 0.1)
    with pytest.raises(oodtool.UsageError, match=r"`z` must have shape \[8\]"):
        filt.score_controls(np.float32(1.0), cands, 0.1)


def test_dtypes_that_are_not_numbers_are_refused(filt, state):
    z, _ = state
    for bad in (np.array(["a"] * 8), np.array([object()] * 8, dtype=object), z.astype(np.complex64)):
        with pytest.raises(oodtool.UsageError, match="must hold numbers"):
            filt.filter(bad, U, oodtool.Uniform(4), 0.1)
    d = filt.filter(z.astype(np.float16), U.astype(np.int8), oodtool.Uniform(4), 0.1)
    assert d.control.dtype == np.float32


def test_observations_must_have_the_declared_shape(filt, state):
    _, obs = state
    o = filt.observer()
    o.observe(obs[0], np.zeros(2))
    # A frame in another layout has the right element count and would
    # encode to garbage.
    for bad in (obs[0].reshape(2, 3), obs[0].reshape(3, 2), obs[0][None]):
        with pytest.raises(oodtool.UsageError, match=r"observation obs` must have shape \[6\]"):
            o.observe(bad, np.zeros(2))
    with pytest.raises(oodtool.UsageError, match=r"`u_prev` must have shape \[2\]"):
        o.observe(obs[0], np.zeros(3))


def test_candidate_counts_are_capped(filt, state):
    z, _ = state
    start = time.monotonic()
    with pytest.raises(oodtool.UsageError, match=f"at most {oodtool.MAX_CANDIDATES}"):
        oodtool.Uniform(k=10**9)
    with pytest.raises(OverflowError):
        oodtool.Uniform(k=-1)
    with pytest.raises(oodtool.UsageError, match=f"at most {oodtool.MAX_CANDIDATES}"):
        filt.filter(z, U, np.zeros((oodtool.MAX_CANDIDATES + 1, 2), np.float32), 0.1)
    assert time.monotonic() - start < 10
    # At the cap, the call is answered.
    s = filt.score_controls(z, oodtool.Uniform(k=oodtool.MAX_CANDIDATES), 0.1)
    assert len(s["scores"]) == oodtool.MAX_CANDIDATES
    with pytest.raises(oodtool.UsageError, match="split the batch"):
        filt.filter_batch(np.tile(z, (64, 1)), np.zeros((64, 2)), oodtool.Uniform(k=oodtool.MAX_CANDIDATES), 0.1)


def test_thread_counts_are_capped_before_any_thread_starts():
    start = time.monotonic()
    with pytest.raises(oodtool.UsageError, match="at most 256 threads"):
        oodtool.Filter.open(BUNDLE, DETECTOR, onnx_threads=100000)
    with pytest.raises(oodtool.UsageError, match="at most 256"):
        oodtool.Filter.open(BUNDLE, DETECTOR, surrogate_threads=100000)
    assert time.monotonic() - start < 30
    assert oodtool.Filter.open(BUNDLE, DETECTOR, onnx_threads=4).dz == 8


def test_a_control_outside_the_bounds_is_rejected_unless_scoring_is_asked_for(filt, state):
    z, _ = state
    outside = np.array([5.0, 0.0], np.float32)
    d = filt.filter(z, outside, oodtool.Uniform(8, seed=1), 0.1)
    assert d.reference_rejected and d.chosen is not None
    assert any("outside the control bounds and counts as OOD" in w for w in d.warnings)
    lenient = oodtool.Filter.open(BUNDLE, DETECTOR, out_of_bounds="score")
    s = lenient.filter(z, outside, oodtool.Uniform(8, seed=1), 0.1)
    assert s.reference_score == d.reference_score
    assert s.reference_rejected == (s.reference_score > s.tau)
    assert any("scored as asked" in w for w in s.warnings)
    with pytest.raises(oodtool.UsageError, match="out_of_bounds"):
        oodtool.Filter.open(BUNDLE, DETECTOR, out_of_bounds="ignore")


def test_a_nan_control_is_named_as_such_and_fails_closed(filt, state):
    z, _ = state
    d = filt.filter(z, np.array([np.nan, 0.0]), oodtool.Uniform(4), 0.1)
    assert d.reference_rejected and np.isinf(d.reference_score)
    assert any("NaN or an infinity" in w for w in d.warnings)
    assert not any("outside the control bounds" in w for w in d.warnings)


def test_a_float32_alpha_is_the_calibrated_level_it_rounds_from(filt, state):
    z, _ = state
    assert filt.threshold(np.float32(0.1)) == filt.threshold(0.1)
    assert filt.filter(z, U, oodtool.Uniform(4), np.float32(0.1)).tau == filt.threshold(0.1)
    with pytest.raises(oodtool.AlphaNotCalibrated):
        filt.threshold(0.1001)


def test_the_fallback_is_needed_only_when_the_reference_is_rejected_and_nothing_is_supported(filt, state):
    z, _ = state
    far = filt.filter(z + 400.0, U, oodtool.Uniform(8), 0.1)
    assert far.reference_rejected and far.all_ood and far.needs_fallback
    near = filt.filter(z, U, oodtool.Uniform(8), 0.1)
    assert near.needs_fallback == (near.reference_rejected and near.all_ood)


def encoded(tmp_path):
    import subprocess

    oodtool_bin = ROOT / "target/debug/oodtool"
    out = tmp_path / "log.npz"
    subprocess.run([str(oodtool_bin), "encode", "--model", str(BUNDLE), "--obs", str(BUNDLE / "obs.npz"),
                    "--out", str(out)], check=True, capture_output=True)
    log = np.load(out)
    ep = log["episode"]
    train, cal = ep % 4 != 0, ep % 4 == 0
    pick = lambda m: (log["z"][m], log["u"][m], log["z_pred"][m])  # noqa: E731
    return pick(train), pick(cal)


def test_fit_checks_z_pred_against_the_dynamics_and_takes_the_option_its_message_names(tmp_path):
    train, cal = encoded(tmp_path)
    with pytest.raises(oodtool.UsageError, match=r"`z_pred` is not the bundle's dynamics .* \(rows 0, "):
        oodtool.Filter.fit(BUNDLE, "knn", (train[0], train[1], train[0]), cal, [0.1], config={"k": 5})
    few = tuple(a[:5] for a in cal)
    with pytest.raises(oodtool.UsageError, match="allow_infinite_threshold") as e:
        oodtool.Filter.fit(BUNDLE, "knn", train, few, [0.1], config={"k": 5})
    assert "--" not in str(e.value).split("pass")[-1]
    f = oodtool.Filter.fit(BUNDLE, "knn", train, few, [0.1], config={"k": 5}, allow_infinite_threshold=True)
    assert np.isinf(f.threshold(0.1))
    with pytest.raises(oodtool.UsageError, match=r"`train.u` must have shape \[n, 2\]"):
        oodtool.Filter.fit(BUNDLE, "knn", (train[0], train[1][:, :1], train[2]), cal, [0.1])
    with pytest.raises(oodtool.UsageError, match="one of each per transition"):
        oodtool.Filter.fit(BUNDLE, "knn", (train[0], train[1][:-1], train[2]), cal, [0.1])


def test_a_grid_over_the_bounds_is_a_candidate_set(filt, state):
    z, _ = state
    s = filt.score_controls(z, oodtool.Grid(3), 0.1)
    assert s["controls"].shape == (9, 2)
    assert s["controls"][0].tolist() == [-1.0, -1.0] and s["controls"][-1].tolist() == [1.0, 1.0]
    with pytest.raises(oodtool.UsageError, match="65536"):
        filt.filter(z, U, oodtool.Grid(1000), 0.1)
    with pytest.raises(oodtool.UsageError, match="between 1 and"):
        oodtool.Grid(0)


def test_each_kind_of_failure_has_its_own_exception_class(tmp_path):
    with pytest.raises(oodtool.InputFileError, match="no-such-bundle") as e:
        oodtool.Filter.open(tmp_path / "no-such-bundle", DETECTOR)
    assert isinstance(e.value, oodtool.UsageError)
    with pytest.raises(oodtool.PluginNotFound, match="knn") as e:
        oodtool.Filter.open(BUNDLE, DETECTOR, plugin_dirs=[tmp_path])
    assert isinstance(e.value, oodtool.UsageError)
    broken = tmp_path / "detector"
    broken.mkdir()
    (broken / "detector.json").write_text("{not json")
    with pytest.raises(oodtool.InputFileError, match="detector.json"):
        oodtool.Filter.open(BUNDLE, broken)
    assert issubclass(oodtool.PluginFailure, oodtool.OodError)
    assert issubclass(oodtool.RuntimeUnavailable, oodtool.OodError)
    assert not issubclass(oodtool.PluginFailure, oodtool.UsageError)
