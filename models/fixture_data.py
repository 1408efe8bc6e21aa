"""The observation sets of the fixtures under models/fixtures/ and the rows a
reference is taken on, shared by make_fixtures.py (JAX) and
make_torch_fixture.py (PyTorch), which run in separate environments: numpy
only."""

import numpy as np

OBS, DU = 6, 2


def observations(seed, episodes=12, steps=15):
    rng = np.random.default_rng(seed)
    n = episodes * steps
    return {
        "obs": rng.normal(size=(n, OBS)).astype(np.float32),
        "u": rng.uniform(-1, 1, size=(n, DU)).astype(np.float32),
        "episode": np.repeat(np.arange(episodes, dtype=np.int64), steps),
        "group": (np.arange(n, dtype=np.int64) % 3),
    }


def transition_rows(episode):
    """The rows that have a successor in their episode (the last step of an
    episode has none), and each one's step index within its episode."""
    idx = np.nonzero(np.append(episode[1:] == episode[:-1], False))[0]
    return idx, (idx - np.searchsorted(episode, episode[idx])).astype(np.int64)
