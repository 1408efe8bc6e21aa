"""Build models/fixtures/torch_mlp, the PyTorch world-model fixture, and its
reference outputs. PyTorch stays out of CI and the default environment (its
PyPI wheel pulls several GB of CUDA packages), so this runs once, from
`models/make_torch_fixture.sh`, and its output is committed:

- bundle.json, encoder.onnx, dynamics.onnx: a Markov model exported by
  `export_torch_markov_bundle` (no JVP graph: PyTorch's exporters cannot
  export `torch.func.jvp` with a dynamic batch);
- obs.npz: 12 episodes of 15 steps (obs, u, episode, group), the layout of
  the JAX fixtures;
- reference.npz: what PyTorch computes for every transition (the last step
  of an episode has none): z, u, z_pred, z_next, episode, t, and
  jac_norm2 = ||J_u F||_F^2 from `torch.func.jacfwd` in float64.

The Rust tests (tests/tests/world_model.rs) check that ONNX Runtime encodes
to the reference and that `sensitivity`'s finite differences match the
autograd norms, without torch. Parameters come from a fixed seed.
"""

import os

import numpy as np
import torch

from fixture_data import DU, OBS, observations, transition_rows
from oodtool_export import export_torch_markov_bundle

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "fixtures", "torch_mlp")
DZ, HIDDEN = 8, 32


class Encoder(torch.nn.Module):
    """obs -> z: Linear, LayerNorm, SiLU, Linear, the usual MLP encoder."""

    def __init__(self):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(OBS, HIDDEN), torch.nn.LayerNorm(HIDDEN), torch.nn.SiLU(),
                                       torch.nn.Linear(HIDDEN, DZ))

    def forward(self, obs):
        return self.net(obs)


class Dynamics(torch.nn.Module):
    """(z, u) -> z + MLP([z, embed(u)]): a residual step with a control
    embedding, LayerNorm and ELU."""

    def __init__(self):
        super().__init__()
        self.embed = torch.nn.Linear(DU, HIDDEN)
        self.net = torch.nn.Sequential(torch.nn.Linear(DZ + HIDDEN, HIDDEN), torch.nn.LayerNorm(HIDDEN),
                                       torch.nn.ELU(), torch.nn.Linear(HIDDEN, DZ))

    def forward(self, z, u):
        return z + self.net(torch.cat([z, torch.tanh(self.embed(u))], dim=-1))


def jac_norm2(dynamics, z, u):
    """||J_u F||_F^2 per row, by forward-mode autograd in float64."""
    dyn64 = Dynamics().double()
    dyn64.load_state_dict({k: v.double() for k, v in dynamics.state_dict().items()})
    one = lambda zz, uu: dyn64(zz[None], uu[None])[0]  # noqa: E731
    jac = torch.func.vmap(torch.func.jacfwd(one, argnums=1))(torch.from_numpy(z).double(),
                                                            torch.from_numpy(u).double())
    return (jac ** 2).sum(dim=(1, 2)).detach().numpy().astype(np.float32)


def main():
    torch.manual_seed(0)
    encoder, dynamics = Encoder().eval(), Dynamics().eval()
    export_torch_markov_bundle(OUT, encoder=encoder, dynamics=dynamics, obs_shape=(OBS,), dz=DZ, du=DU,
                               u_low=[-1.0, -1.0], u_high=[1.0, 1.0], name="torch_mlp")
    obs_set = observations(3)
    with torch.no_grad():
        z = encoder(torch.from_numpy(obs_set["obs"])).numpy()
    ep = obs_set["episode"]
    idx, t = transition_rows(ep)
    u = obs_set["u"][idx]
    with torch.no_grad():
        z_pred = dynamics(torch.from_numpy(z[idx]), torch.from_numpy(u)).numpy()
    np.savez(os.path.join(OUT, "obs.npz"), **obs_set)
    np.savez(os.path.join(OUT, "reference.npz"), z=z[idx], u=u, z_pred=z_pred, z_next=z[idx + 1], episode=ep[idx],
             t=t, jac_norm2=jac_norm2(dynamics, z[idx], u))
    print(f"wrote {OUT}: {len(idx)} transitions, torch {torch.__version__}")


if __name__ == "__main__":
    main()
