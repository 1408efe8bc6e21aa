"""oodtool.Monitor over the committed fixture filter: no alarm on the data's
own states, an alarm far from them, save and restore on the same path, and
its arguments refused clearly."""

from pathlib import Path

import numpy as np
import pytest

import oodtool

ROOT = Path(__file__).resolve().parents[3]
BUNDLE = ROOT / "models/fixtures/mlp"
DETECTOR = ROOT / "tests/fixtures/detectors/mlp-knn"


@pytest.fixture(scope="module")
def filt():
    return oodtool.Filter.open(BUNDLE, DETECTOR)


def states(f):
    obs = np.load(BUNDLE / "obs.npz")
    o = f.observer()
    zs = []
    for t in range(len(obs["obs"])):
        if t > 0 and obs["episode"][t] != obs["episode"][t - 1]:
            o.reset()
        zs.append(o.observe(obs["obs"][t], np.zeros(2)))
    return np.array(zs), obs["u"]


def test_the_monitor_alarms_far_from_the_data_and_not_on_it(filt):
    zs, us = states(filt)
    m = oodtool.Monitor(filt, delta=0.01)
    for z, u in zip(zs, us):
        step = m.update(filt.filter(z, u, oodtool.Uniform(8, seed=0), 0.1))
        assert not step["alarm"]
    fired = None
    for t in range(60):
        step = m.update(filt.filter(zs[0] + 5.0, us[0], oodtool.Uniform(8, seed=t), 0.1))
        if step["alarm"] and fired is None:
            fired = step["alarm_at"]
    assert fired is not None and fired > len(zs)


def test_a_restored_monitor_goes_on_the_same_path(filt):
    scores = np.linspace(0.0, 3.0, 200).astype(np.float32)
    whole = oodtool.Monitor(filt, martingale="jumper", seed=3, aci_gamma=0.01)
    path = [whole.update(float(s)) for s in scores]
    first = oodtool.Monitor(filt, martingale="jumper", seed=3, aci_gamma=0.01)
    for s in scores[:80]:
        first.update(float(s))
    again = oodtool.Monitor.restore(filt, first.state())
    assert [again.update(float(s)) for s in scores[80:]] == path[80:]
    assert path[-1]["aci_alpha"] is not None and again.aci_tau is not None


def test_bad_arguments_are_refused(filt):
    for kwargs in ({"delta": 0.0}, {"martingale": "kelly"}, {"reference": "x"}, {"eps": 2.0, "martingale": "power"},
                   {"aci_gamma": 0.9}):
        with pytest.raises(oodtool.UsageError):
            oodtool.Monitor(filt, **kwargs)
    m = oodtool.Monitor(filt)
    with pytest.raises(oodtool.UsageError, match=r"\[0, 1\]"):
        m.update_p_value(1.5)
    with pytest.raises(oodtool.UsageError, match="Decision or a score"):
        m.update("high")
    with pytest.raises(oodtool.UsageError, match="not a monitor state"):
        oodtool.Monitor.restore(filt, "{}")
    # An unscorable transition ranks above every calibration score.
    assert m.update(float("nan"))["p_value"] < 0.05


def test_a_filter_that_owns_a_monitor_reports_it_in_every_decision():
    f = oodtool.Filter.open(BUNDLE, DETECTOR, monitor={"delta": 0.01, "seed": 0})
    zs, us = states(f)
    for z, u in zip(zs, us):
        d = f.filter(z, u, oodtool.Uniform(8, seed=0), 0.1)
        assert d.monitor is not None and not d.monitor["alarm"]
    for t in range(60):
        d = f.filter(zs[0] + 5.0, us[0], oodtool.Uniform(8, seed=t), 0.1)
    assert d.monitor["alarm"] and d.monitor["t"] == len(zs) + 60
    saved = f.monitor_state()
    f.reset_monitor()
    assert f.filter(zs[0], us[0], oodtool.Uniform(8), 0.1).monitor["t"] == 1
    f.restore_monitor(saved)
    assert f.filter(zs[0], us[0], oodtool.Uniform(8), 0.1).monitor["t"] == len(zs) + 61
    plain = oodtool.Filter.open(BUNDLE, DETECTOR)
    assert plain.filter(zs[0], us[0], oodtool.Uniform(8), 0.1).monitor is None and plain.monitor_state() is None
    with pytest.raises(oodtool.UsageError, match="unknown key"):
        oodtool.Filter.open(BUNDLE, DETECTOR, monitor={"alpha": 0.1})
    with pytest.raises(oodtool.UsageError, match="owns no monitor"):
        plain.restore_monitor(saved)
