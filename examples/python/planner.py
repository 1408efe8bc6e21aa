"""A planner's loop through the oodtool Python package: each step it encodes
the observation, proposes a control, and asks the filter whether that
control is safe from here; a rejected control is replaced by the filter's
choice, and a state where every candidate is OOD takes the fallback (stop).

Runs on the committed fixture bundle and detector by default:

    python examples/python/planner.py [BUNDLE DETECTOR OBS.npz]
"""

import sys
from pathlib import Path

import numpy as np

import oodtool

ROOT = Path(__file__).resolve().parents[2]


def main(bundle, detector, obs_file):
    f = oodtool.Filter.open(bundle, detector)
    obs = np.load(obs_file)
    rng = np.random.default_rng(0)
    observer = f.observer()
    u_prev = np.zeros(f.du, np.float32)
    kept = replaced = stopped = 0
    for t in range(len(obs["obs"])):
        if t > 0 and obs["episode"][t] != obs["episode"][t - 1]:
            observer.reset()
        z = observer.observe(obs["obs"][t], u_prev)
        u_ref = rng.uniform(-1.0, 1.0, f.du).astype(np.float32)  # the planner's proposal
        d = f.filter(z, u_ref, oodtool.Uniform(k=16, seed=t), 0.1)
        if d.needs_fallback:
            stopped += 1
            u = np.zeros(f.du, np.float32)  # the fallback
        elif d.chosen is None:
            kept += 1
            u = d.control
        else:
            replaced += 1
            u = d.control
        u_prev = u
    print(f"{kept + replaced + stopped} steps: {kept} proposals kept, {replaced} replaced, "
          f"{stopped} with no supported control (fallback); tau = {f.threshold(0.1):.4g}")


if __name__ == "__main__":
    args = sys.argv[1:] or [
        ROOT / "models/fixtures/mlp",
        ROOT / "tests/fixtures/detectors/mlp-knn",
        ROOT / "models/fixtures/mlp/obs.npz",
    ]
    main(*args)
