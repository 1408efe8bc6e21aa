"""Loading the Dubins observation sets (`oodtool-dubins generate`) as transitions.

A split's npz has `image` uint8 [N, 32, 32, 3], `u` [N, 1], `episode` [N] (steps
of an episode consecutive), and per-step `state`, `expert`, `near`, `t`.
`u[i]` is applied at image i; the last step of an episode has no successor, so
the transitions are the rows i with episode[i] == episode[i + 1], paired with
image i + 1. The test split also carries `image_next`, `du_levels`,
`u_perturbed` [N, P, 1] and `image_next_perturbed` [N, P, 32, 32, 3].
"""

import numpy as np


class Split:
    def __init__(self, path):
        with np.load(path) as f:
            self.arrays = {k: f[k] for k in f.files}
        a = self.arrays
        ep = a["episode"]
        self.rows = np.flatnonzero(np.append(ep[1:] == ep[:-1], False))  # transitions t -> t+1
        self.image = a["image"]
        self.u = a["u"].astype(np.float32)

    def __len__(self):
        return len(self.rows)

    def label(self, name):
        """A per-step label at the transitions' first steps."""
        return self.arrays[name][self.rows]

    def batch(self, idx):
        """The transitions idx (indices into self.rows)."""
        r = self.rows[idx]
        return {"obs": self.image[r], "obs_next": self.image[r + 1], "u": self.u[r]}


def batch_indices(seed, step, n, batch_size):
    """The minibatch of a step: a function of (seed, step) alone, so a run
    resumed at any step draws the same batches as one that never stopped."""
    return np.random.default_rng([seed, step]).integers(0, n, size=batch_size)
