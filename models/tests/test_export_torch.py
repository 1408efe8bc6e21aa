"""The PyTorch half of the export helper checks every graph it writes in
ONNX Runtime against the module and leaves no bundle when one does not
convert or does not agree. Needs torch, which CI does not install: run by
`models/make_torch_fixture.sh` in its own environment, skipped elsewhere."""

import json
import os

import pytest

torch = pytest.importorskip("torch")

from oodtool_export import ExportError, export_torch_markov_bundle  # noqa: E402

DZ, DU = 4, 2


class Encoder(torch.nn.Module):
    def forward(self, obs):
        return torch.tanh(obs[:, :DZ])


class Dynamics(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(DZ + DU, DZ)

    def forward(self, z, u):
        return z + 0.1 * torch.tanh(self.lin(torch.cat([z, u], dim=-1)))


class FixedBatch(Dynamics):
    def forward(self, z, u):
        return super().forward(z, u).view(3, DZ)  # the example's batch, written in


class ExportsOtherwise(Dynamics):
    def forward(self, z, u):
        out = super().forward(z, u)
        return out * 2 if torch.compiler.is_exporting() else out


def export(out, dyn):
    return export_torch_markov_bundle(out, encoder=Encoder(), dynamics=dyn, obs_shape=(6,), dz=DZ, du=DU,
                                      u_low=[-1, -1], u_high=[1, 1])


def test_a_good_export_is_checked_and_written_without_a_jvp_graph(tmp_path):
    torch.manual_seed(0)
    out = tmp_path / "good"
    manifest = export(str(out), Dynamics())
    assert sorted(os.listdir(out)) == ["bundle.json", "dynamics.onnx", "encoder.onnx"]
    written = json.loads((out / "bundle.json").read_text())
    assert written == manifest and "jvp" not in written and written["name"] == "good"
    assert not (tmp_path / "good.export-tmp").exists()


def test_the_modules_keep_their_training_mode(tmp_path):
    dyn = Dynamics().train()
    export(str(tmp_path / "b"), dyn)
    assert dyn.training


def test_a_forward_that_fixes_the_batch_is_refused_with_the_way_out(tmp_path):
    out = tmp_path / "fixed"
    with pytest.raises(ExportError) as e:
        export(str(out), FixedBatch())
    text = str(e.value)
    assert "dynamics.onnx" in text and "x.reshape(x.shape[0], -1)" in text, text
    assert not out.exists() and not (tmp_path / "fixed.export-tmp").exists()


def test_a_graph_that_disagrees_with_the_module_is_refused_naming_the_difference(tmp_path):
    torch.manual_seed(0)
    out = tmp_path / "otherwise"
    with pytest.raises(ExportError) as e:
        export(str(out), ExportsOtherwise())
    text = str(e.value)
    assert "dynamics.onnx" in text and "differs from PyTorch by up to" in text, text
    assert not out.exists()


def test_an_existing_bundle_survives_a_failed_export(tmp_path):
    out = tmp_path / "b"
    export(str(out), Dynamics())
    before = (out / "dynamics.onnx").read_bytes()
    with pytest.raises(ExportError):
        export(str(out), ExportsOtherwise())
    assert (out / "dynamics.onnx").read_bytes() == before
