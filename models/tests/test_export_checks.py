"""The export helper checks every graph it writes in ONNX Runtime against
JAX, and leaves no bundle when one does not load or does not agree."""

import json
import os

import jax
import jax.numpy as jnp
import pytest

from oodtool_export import ExportError, export_markov_bundle

DZ, DU = 4, 2


def encoder(obs):
    return jnp.tanh(obs[:, :DZ])


def dynamics(z, u):
    return z + 0.1 * jnp.tanh(z) * u[:, :1] + 0.05 * u[:, 1:]


def export(out, dyn):
    return export_markov_bundle(out, encoder=encoder, dynamics=dyn, obs_shape=(6,), dz=DZ, du=DU,
                                u_low=[-1, -1], u_high=[1, 1])


def test_a_good_export_is_checked_and_written(tmp_path):
    out = tmp_path / "good"
    manifest = export(str(out), dynamics)
    assert sorted(os.listdir(out)) == ["bundle.json", "dynamics.onnx", "encoder.onnx", "jvp.onnx"]
    assert json.loads((out / "bundle.json").read_text())["name"] == "good" == manifest["name"]
    assert not (tmp_path / "good.export-tmp").exists()


def test_a_graph_onnx_runtime_refuses_is_named_with_its_cause(tmp_path):
    out = tmp_path / "mixed_max"

    def mixed(z, u):
        return z + jnp.maximum(1, z) * u[:, :1]  # an int and a float operand

    with pytest.raises(ExportError) as e:
        export(str(out), mixed)
    text = str(e.value)
    assert "dynamics.onnx" in text and "cannot load" in text and "jnp.maximum(1.0, x)" in text, text
    assert not out.exists() and not (tmp_path / "mixed_max.export-tmp").exists()


def test_a_custom_vjp_dynamics_is_refused_with_the_way_out(tmp_path):
    @jax.custom_vjp
    def squash(x):
        return jnp.tanh(x)

    squash.defvjp(lambda x: (jnp.tanh(x), x), lambda x, g: (g * (1 - jnp.tanh(x) ** 2),))

    def custom(z, u):
        return z + squash(z * u[:, :1])

    out = tmp_path / "custom"
    with pytest.raises(ExportError) as e:
        export(str(out), custom)
    text = str(e.value)
    assert "jvp.onnx" in text and "custom_jvp" in text, text
    assert not out.exists()


def test_an_existing_bundle_survives_a_failed_export(tmp_path):
    out = tmp_path / "b"
    export(str(out), dynamics)
    before = (out / "dynamics.onnx").read_bytes()
    with pytest.raises(ExportError):
        export(str(out), lambda z, u: z + jnp.maximum(1, z) * u[:, :1])
    assert (out / "dynamics.onnx").read_bytes() == before
