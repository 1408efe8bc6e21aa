"""The reference side of `cargo bench -p oodtool-tests --bench encode_file`:
`oodtool encode`'s work written plainly with numpy and onnxruntime's Python
API, one intra-op thread, batches of 1024.

    python models/bench_encode_reference.py BUNDLE OBS.npz OUT.npz

Reads a line per round from stdin and answers each with one JSON line, the
seconds one pass took: load the observation file, run the encoder over
every step and the dynamics over every transition, and save the latent
file (z, u, z_pred, z_next, episode, t) with np.savez. The rounds alternate
with oodtool's in the benchmark, so both see the same machine.
"""

import json
import sys
import time

import numpy as np

from bench_reference import BATCH, session


def main():
    bundle, obs_path, out_path = sys.argv[1:4]
    manifest = json.load(open(f"{bundle}/bundle.json"))
    (obs_spec,) = manifest["observations"]
    enc_input = manifest["encoder"]["observation_inputs"][obs_spec["name"]]
    (enc_output,) = manifest["encoder"]["latent_outputs"].values()
    dyn = manifest["dynamics"]
    (dyn_input,) = dyn["latent_inputs"].values()
    enc = session(f"{bundle}/{manifest['encoder']['file']}")
    dynamics = session(f"{bundle}/{dyn['file']}")

    def one_pass():
        f = np.load(obs_path)
        obs, u, episode = f[obs_spec["name"]], f["u"], f["episode"]
        n = len(u)
        z = np.concatenate(
            [enc.run([enc_output], {enc_input: obs[i:i + BATCH]})[0] for i in range(0, n, BATCH)]
        )
        rows = np.flatnonzero(episode[1:] == episode[:-1])
        starts = np.r_[0, np.flatnonzero(episode[1:] != episode[:-1]) + 1]
        t = rows - starts[np.searchsorted(starts, rows, side="right") - 1]
        zr, ur = z[rows], u[rows]
        z_pred = np.concatenate(
            [
                dynamics.run(None, {dyn_input: zr[i:i + BATCH], dyn["control_input"]: ur[i:i + BATCH]})[0]
                for i in range(0, len(rows), BATCH)
            ]
        )
        np.savez(out_path, z=zr, u=ur, z_pred=z_pred, z_next=z[rows + 1], episode=episode[rows], t=t)

    for _ in sys.stdin:
        start = time.perf_counter()
        one_pass()
        print(json.dumps({"seconds": time.perf_counter() - start}), flush=True)


if __name__ == "__main__":
    main()
