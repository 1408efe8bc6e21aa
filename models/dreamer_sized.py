"""Export a DreamerV3-sized RSSM (deter 512, 32 x 32 categorical) with random weights and a peaked prior, and an
observation file for it, for the study of surrogates on categorical latents (models/categorical_study.sh).

    deps/pyenv/bin/python models/dreamer_sized.py --out target/cat/dreamer

Too large to commit (about 20 MB of graphs); the small committed fixture with the same property is
models/fixtures/rssm_sparse (models/make_fixtures.py).
"""

import argparse
import os

import jax
import numpy as np

from make_fixtures import rssm_functions
from oodtool_export import export_recurrent_bundle

DETER, GROUPS, CLASSES, OBS_DIM, DU = 512, 32, 32, 64, 2


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="folder for the bundle (created); obs.npz goes inside it")
    p.add_argument("--episodes", type=int, default=110)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--peak", type=float, default=6.0, help="logit bias range: larger leaves more classes unused")
    args = p.parse_args()
    observe, imagine, imagine_diff = rssm_functions(jax.random.PRNGKey(11), DETER, GROUPS, CLASSES, obs_dim=OBS_DIM,
                                                    hidden=256, peak=args.peak)
    export_recurrent_bundle(args.out, observe=observe, imagine=imagine, imagine_diff=imagine_diff,
                            obs_shape=(OBS_DIM,), deter=DETER, stoch=(GROUPS, CLASSES), du=DU, u_low=[-1, -1],
                            u_high=[1, 1], name="dreamer_sized")
    rng = np.random.default_rng(12)
    n = args.episodes * args.steps
    np.savez(os.path.join(args.out, "obs.npz"),
             obs=rng.normal(size=(n, OBS_DIM)).astype(np.float32),
             u=rng.uniform(-1, 1, size=(n, DU)).astype(np.float32),
             episode=np.repeat(np.arange(args.episodes, dtype=np.int64), args.steps))
    print("wrote", args.out)


if __name__ == "__main__":
    main()
