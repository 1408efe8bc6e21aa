"""The Python package against the Rust API, on the committed fixture bundle
and detector: `oodtool filter` (the Rust filter behind the CLI) replays a log,
and the package must give the same candidates, scores and decisions."""

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import oodtool

ROOT = Path(__file__).resolve().parents[3]
BUNDLE = ROOT / "models/fixtures/mlp"
DETECTOR = ROOT / "tests/fixtures/detectors/mlp-knn"
OODTOOL = Path(os.environ.get("OODTOOL_BIN", ROOT / "target/debug/oodtool"))


def cli(*args, cwd):
    out = subprocess.run([str(OODTOOL), *map(str, args)], cwd=cwd, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("work")
    cli("encode", "--model", BUNDLE, "--obs", BUNDLE / "obs.npz", "--out", "log.npz", cwd=d)
    cli("filter", "--model", BUNDLE, "--detector", DETECTOR, "--log", "log.npz",
        "--candidates", "16", "--seed", "3", "--out", "steps.jsonl", cwd=d)
    return d


@pytest.fixture(scope="module")
def filt():
    return oodtool.Filter.open(BUNDLE, DETECTOR)


def close(a, b, rtol=1e-6):
    np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), rtol=rtol, atol=0)


# The CLI replays the log a state at a time (17 queries to FAISS), the batch
# call scores every state's candidates at once; FAISS computes the distances
# of 20 or more queries through BLAS as |x|^2 + |y|^2 - 2 x.y, which differs
# from the direct sum by up to about 2e-4 relative on some CPUs.
SCORE_RTOL = 1e-3


def test_decisions_equal_the_rust_filter(work, filt):
    log = np.load(work / "log.npz")
    steps = [json.loads(line) for line in (work / "steps.jsonl").read_text().splitlines()]
    audit = np.load(work / "steps.candidates.npz")
    ds = filt.filter_batch(log["z"], log["u"], oodtool.Uniform(16, seed=3), 0.1)
    assert len(ds) == len(steps) == len(log["z"])
    for i, (d, s) in enumerate(zip(ds, steps)):
        np.testing.assert_array_equal(d.candidates, audit["candidates"][i])
        close(d.candidate_scores, audit["candidate_scores"][i], SCORE_RTOL)
        assert d.reference_rejected == bool(s["reference_rejected"]), i
        assert (d.chosen is None) == (s["chosen"] == "reference"), i
        if d.chosen is not None:
            assert d.chosen == int(s["chosen"]), i
        close(d.control, s["u"])
        close([d.reference_score], [s["reference_score"]], SCORE_RTOL)
        assert d.all_ood == bool(s["all_ood"])


def test_single_state_verbs_agree_with_the_batch(work, filt):
    log = np.load(work / "log.npz")
    z, u = log["z"][0], log["u"][0]
    d = filt.filter(z, u, oodtool.Uniform(16, seed=3), 0.1)
    b = filt.filter_batch(log["z"][:1], log["u"][:1], oodtool.Uniform(16, seed=3), 0.1)[0]
    np.testing.assert_array_equal(d.candidate_scores, b.candidate_scores)
    s = filt.score_controls(z, d.candidates, 0.1)
    # The filter's dynamics batch also holds the reference control (17 rows
    # against 16), which ONNX Runtime may round differently by one ulp.
    close(s["scores"], d.candidate_scores)
    assert list(s["ood"]) == [bool(x > s["tau"]) for x in s["scores"]]
    inside, best, best_score = filt.in_avoid_set(z + 40.0, oodtool.Uniform(16, seed=3), 0.1)
    assert inside and 0 <= best < 16 and best_score > filt.threshold(0.1)


def test_the_observer_reproduces_encode(work, filt):
    log = np.load(work / "log.npz")
    obs = np.load(BUNDLE / "obs.npz")
    o = filt.observer()
    ep = obs["episode"]
    for t in range(5):
        assert ep[t] == ep[0]
        close(o.observe(obs["obs"][t], np.zeros(2)), log["z"][t])


def test_inputs_are_converted_or_refused_clearly(work, filt):
    log = np.load(work / "log.npz")
    z32 = log["z"][0]
    ref = filt.filter(z32, log["u"][0], oodtool.Uniform(8, seed=1), 0.1)
    as64 = filt.filter(z32.astype(np.float64), log["u"][0].tolist(), oodtool.Uniform(8, seed=1), 0.1)
    np.testing.assert_array_equal(ref.candidate_scores, as64.candidate_scores)
    strided = np.stack([z32, z32], axis=1)[:, 0]  # not C-contiguous
    assert not strided.flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(
        filt.filter(strided, log["u"][0], oodtool.Uniform(8, seed=1), 0.1).candidate_scores,
        ref.candidate_scores,
    )
    with pytest.raises(oodtool.UsageError, match="numbers"):
        filt.filter(np.array(["a"] * 8), log["u"][0], oodtool.Uniform(8), 0.1)
    with pytest.raises(oodtool.UsageError, match=r"`z` must have shape \[8\]; it has shape \[3\]"):
        filt.filter(z32[:3], log["u"][0], oodtool.Uniform(8), 0.1)
    with pytest.raises(oodtool.AlphaNotCalibrated, match="not calibrated"):
        filt.filter(z32, log["u"][0], oodtool.Uniform(8), 0.37)


def test_threads_sharing_one_filter_get_the_serial_answers(work, filt):
    log = np.load(work / "log.npz")
    want = [filt.filter(log["z"][i], log["u"][i], oodtool.Uniform(16, seed=i), 0.1).candidate_scores
            for i in range(8)]
    got = [None] * 8

    def run(i):
        got[i] = filt.filter(log["z"][i], log["u"][i], oodtool.Uniform(16, seed=i), 0.1).candidate_scores

    threads = [threading.Thread(target=run, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for w, g in zip(want, got):
        np.testing.assert_array_equal(w, g)


def test_fit_in_memory_matches_the_cli_detector(tmp_path):
    # The committed detector: episodes split 0.6/0.4 with seed 0, kNN k = 5.
    cli("split", "--data", BUNDLE / "obs.npz", "--fractions", "0.6,0.4", "--names", "train,cal",
        "--seed", "0", "--out-prefix", "obs", cwd=tmp_path)
    for part in ("train", "cal"):
        cli("encode", "--model", BUNDLE, "--obs", f"obs_{part}.npz", "--out", f"{part}.npz", cwd=tmp_path)
    train, cal = np.load(tmp_path / "train.npz"), np.load(tmp_path / "cal.npz")
    f = oodtool.Filter.fit(BUNDLE, "knn", train, (cal["z"], cal["u"], cal["z_pred"]), [0.1, 0.05],
                           config={"k": 5})
    committed = oodtool.Filter.open(BUNDLE, DETECTOR)
    for a in (0.1, 0.05):
        assert f.threshold(a) == pytest.approx(committed.threshold(a), rel=1e-6)
    with pytest.raises(oodtool.UsageError, match="also training transitions"):
        oodtool.Filter.fit(BUNDLE, "knn", train, train, [0.1], config={"k": 5})


def test_the_example_planner_runs():
    out = subprocess.run([sys.executable, str(ROOT / "examples/python/planner.py")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "steps" in out.stdout


def test_the_lookahead_filter_is_the_one_step_filter_at_horizon_one(work, filt):
    log = np.load(work / "log.npz")
    cands = np.linspace(-0.9, 0.9, 12, dtype=np.float32).reshape(6, 2)
    for i in (0, 5, 11):
        z, u = log["z"][i], log["u"][i]
        one = filt.filter(z, u, cands, 0.1)
        ahead = filt.filter_ahead(z, u, cands, 0.1, 1)
        assert (ahead.chosen, ahead.best_candidate) == (one.chosen, one.best_candidate)
        close(ahead.candidate_scores, one.candidate_scores)
        # A longer rollout's score is its worst transition: never below the first.
        for rollout in ("held", "least_ood"):
            longer = filt.filter_ahead(z, u, cands, 0.1, 4, rollout)
            assert np.all(longer.candidate_scores >= one.candidate_scores * (1 - 1e-5))
    with pytest.raises(oodtool.UsageError, match="1..=64"):
        filt.filter_ahead(log["z"][0], log["u"][0], cands, 0.1, 0)
    with pytest.raises(oodtool.UsageError, match="rollout"):
        filt.filter_ahead(log["z"][0], log["u"][0], cands, 0.1, 2, "greedy")
