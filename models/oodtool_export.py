"""Export a JAX world model as an oodtool bundle.

A bundle is a folder with `bundle.json` (the manifest, documented in the
README) and three ONNX graphs, all with a dynamic batch dimension first:

- encoder   obs -> z                         (Markov encoder)
- dynamics  (z, u) -> z_pred
- jvp       (z, u, v) -> (z_pred, J_u F(z, u) v), from jax.jvp

Use it for your own model:

    from oodtool_export import export_markov_bundle
    export_markov_bundle("my_bundle", encoder=enc_fn, dynamics=dyn_fn,
                         obs_shape=(64,), dz=32, du=2, u_low=[-1, -1], u_high=[1, 1])

where `enc_fn(obs[B, ...]) -> z[B, dz]` and `dyn_fn(z[B, dz], u[B, du]) -> z_pred[B, dz]`
are pure JAX functions with their parameters closed over.

Every graph is checked before the bundle is left in place: it must load in
ONNX Runtime and agree with the JAX function on random inputs (batch 3).
Otherwise `ExportError` names the graph, the worst difference and the likely
cause, and no bundle is written (the export is staged beside `out_dir` and
renamed in). Two known ways real exports break:

- `jnp.maximum(1, x)` (an int and a float) becomes an ONNX `Max` with mixed
  int32/float operands, which ONNX Runtime refuses to load: write
  `jnp.maximum(1.0, x)`.
- A `jax.custom_vjp` function in the dynamics has no forward-mode rule, so
  `jax.jvp` (the JVP graph) fails: give it a `jax.custom_jvp` instead (or
  express it with primitives JAX differentiates), and keep the custom_vjp
  for training only.
"""

import contextlib
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
from jax2onnx import to_onnx

SCHEMA_VERSION = 1
# ONNX Runtime's float32 kernels may reorder sums: agreement within this.
RTOL, ATOL = 1e-4, 1e-5


class ExportError(RuntimeError):
    """A graph that does not load in ONNX Runtime or does not agree with JAX."""


def _hint(text):
    if "Max" in text or "Min" in text:
        return (" Likely cause: jnp.maximum/jnp.minimum with an int and a float operand (jnp.maximum(1, x));"
                " write jnp.maximum(1.0, x).")
    if "custom_vjp" in text or "forward-mode" in text or "custom_lin" in text:
        return (" Likely cause: a jax.custom_vjp function, which has no forward-mode (JVP) rule; give it a"
                " jax.custom_jvp, or export a version without the custom_vjp.")
    return ""


def _example(spec, rng):
    """A random batch of 3 for one input spec."""
    if isinstance(spec, jax.ShapeDtypeStruct):
        return rng.integers(0, 256, size=(3,) + tuple(spec.shape[1:]), dtype=np.uint8)
    return rng.standard_normal((3,) + tuple(spec[1:])).astype(np.float32)


def _check(fn, inputs, input_names, output_names, path):
    import onnxruntime as ort

    graph = os.path.basename(path)
    try:
        session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    except Exception as e:  # noqa: BLE001 - any load failure is the export's fault
        raise ExportError(f"{graph}: ONNX Runtime cannot load the graph: {e}.{_hint(str(e))}") from e
    rng = np.random.default_rng(0)
    args = [_example(s, rng) for s in inputs]
    try:
        want = fn(*[jnp.asarray(a) for a in args])
    except Exception as e:  # noqa: BLE001
        raise ExportError(f"{graph}: the JAX function fails on example inputs: {e}.{_hint(str(e))}") from e
    want = want if isinstance(want, (tuple, list)) else (want,)
    got = session.run(output_names, dict(zip(input_names, args)))
    for name, w, g in zip(output_names, want, got):
        w = np.asarray(w, np.float64)
        g = np.asarray(g, np.float64)
        if w.shape != g.shape:
            raise ExportError(f"{graph}: output `{name}` has shape {g.shape} in ONNX Runtime, {w.shape} in JAX")
        if not np.allclose(g, w, rtol=RTOL, atol=ATOL):
            worst = float(np.max(np.abs(g - w)))
            raise ExportError(
                f"{graph}: output `{name}` differs from JAX by up to {worst:.3g} (tolerance rtol {RTOL}, atol {ATOL}):"
                " an op the converter translates with other semantics, or a dtype the graph truncates")


def _save(fn, inputs, input_names, output_names, path):
    try:
        model = to_onnx(fn, inputs, input_names=input_names, output_names=output_names,
                        model_name=os.path.basename(path))
    except Exception as e:  # noqa: BLE001
        raise ExportError(f"{os.path.basename(path)}: jax2onnx cannot convert it: {e}.{_hint(str(e))}") from e
    with open(path, "wb") as f:
        f.write(model.SerializeToString())
    _check(fn, inputs, input_names, output_names, path)


@contextlib.contextmanager
def _staged(out_dir):
    """A folder beside `out_dir` to write the bundle into; renamed into place
    when every graph checked out, removed otherwise."""
    out_dir = os.path.normpath(out_dir)
    stage = out_dir + ".export-tmp"
    shutil.rmtree(stage, ignore_errors=True)
    os.makedirs(stage)
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if os.path.isdir(out_dir):
        shutil.rmtree(out_dir)
    os.rename(stage, out_dir)


def jvp_of(dynamics):
    """(z, u, v) -> (F(z, u), J_u F(z, u) v): a forward-mode derivative along v."""

    def jvp(z, u, v):
        return jax.jvp(lambda uu: dynamics(z, uu), (u,), (v,))

    return jvp


def _obs_spec(obs_shape, obs_dtype):
    """The encoder's input spec: a shape tuple for float32 (as before), a
    ShapeDtypeStruct with a symbolic batch dimension for uint8."""
    if obs_dtype == "float32":
        return ("B",) + tuple(obs_shape)
    if obs_dtype == "uint8":
        (b,) = jax.export.symbolic_shape("B")
        return jax.ShapeDtypeStruct((b,) + tuple(obs_shape), jnp.uint8)
    raise ValueError(f"obs_dtype must be 'float32' or 'uint8', not {obs_dtype!r}")


def export_markov_bundle(out_dir, *, encoder, dynamics, obs_shape, dz, du, u_low, u_high, name=None, obs_name="obs",
                         prior_std=None, obs_dtype="float32"):
    """`prior_std(z, u) -> std[B, dz]`, if given, makes the dynamics a Gaussian
    prior with mean `dynamics(z, u)`; `oodtool encode --samples K` samples it.
    `obs_dtype="uint8"` makes the encoder take uint8 observations (an image
    encoder that scales to [0, 1] inside the graph)."""
    with _staged(out_dir) as stage:
        return _markov(stage, out_dir, encoder, dynamics, obs_shape, dz, du, u_low, u_high, name, obs_name, prior_std,
                       obs_dtype)


def _markov(out_dir, final_dir, encoder, dynamics, obs_shape, dz, du, u_low, u_high, name, obs_name, prior_std,
            obs_dtype):
    obs_spec = _obs_spec(obs_shape, obs_dtype)
    _save(encoder, [obs_spec], [obs_name], ["z"], os.path.join(out_dir, "encoder.onnx"))
    if prior_std is None:
        _save(dynamics, [("B", dz), ("B", du)], ["z", "u"], ["z_pred"], os.path.join(out_dir, "dynamics.onnx"))
    else:
        _save(lambda z, u: (dynamics(z, u), prior_std(z, u)), [("B", dz), ("B", du)], ["z", "u"], ["z_pred", "z_std"],
              os.path.join(out_dir, "dynamics.onnx"))
    _save(jvp_of(dynamics), [("B", dz), ("B", du), ("B", du)], ["z", "u", "v"], ["z_pred", "jvp"],
          os.path.join(out_dir, "jvp.onnx"))
    manifest = {
        "format": "oodtool-world-model",
        "schema_version": SCHEMA_VERSION,
        "name": name or os.path.basename(os.path.normpath(final_dir)),
        "observations": [{"name": obs_name, "shape": list(obs_shape), "dtype": obs_dtype}],
        "latent": [{"name": "z", "shape": [dz]}],
        "control": {"dim": du, "low": [float(x) for x in u_low], "high": [float(x) for x in u_high]},
        "encoder": {
            "kind": "markov",
            "file": "encoder.onnx",
            "observation_inputs": {obs_name: obs_name},
            "latent_outputs": {"z": "z"},
        },
        "dynamics": {
            "file": "dynamics.onnx",
            "latent_inputs": {"z": "z"},
            "control_input": "u",
            "latent_outputs": {"z": "z_pred"},
            **({"prior": {"z": {"kind": "gaussian", "mean": "z_pred", "std": "z_std"}}} if prior_std else {}),
        },
        "jvp": {
            "file": "jvp.onnx",
            "latent_inputs": {"z": "z"},
            "control_input": "u",
            "tangent_input": "v",
            "latent_outputs": {"z": "z_pred"},
            "tangent_outputs": {"z": "jvp"},
        },
    }
    with open(os.path.join(out_dir, "bundle.json"), "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    return manifest


def export_recurrent_bundle(out_dir, *, observe, imagine, imagine_diff, obs_shape, deter, stoch, du, u_low, u_high,
                            name=None, obs_name="obs"):
    """Export a DreamerV3-style recurrent model (deter first, then stoch).

    - observe(deter_prev, stoch_prev, u_prev, obs) -> (deter, stoch_mode, stoch_probs): the posterior step;
    - imagine(deter, stoch, u) -> (deter_next, stoch_mode_next, stoch_probs_next): the prior step;
    - imagine_diff(deter, stoch, u) -> (deter_next, stoch_probs_next): the differentiable outputs the JVP is taken on
      (the one-hot mode has zero derivative).

    `stoch` is (groups, classes). The latent used for scoring is (deter, one-hot mode); the JVP graph returns the
    tangents of deter and of the class probabilities.
    """
    with _staged(out_dir) as stage:
        return _recurrent(stage, out_dir, observe, imagine, imagine_diff, obs_shape, deter, stoch, du, u_low, u_high,
                          name, obs_name)


def _recurrent(out_dir, final_dir, observe, imagine, imagine_diff, obs_shape, deter, stoch, du, u_low, u_high, name,
               obs_name):
    g, c = stoch
    obs_spec = ("B",) + tuple(obs_shape)
    _save(observe, [("B", deter), ("B", g, c), ("B", du), obs_spec], ["deter_prev", "stoch_prev", "u_prev", obs_name],
          ["deter", "stoch_mode", "stoch_probs"], os.path.join(out_dir, "observe.onnx"))
    _save(imagine, [("B", deter), ("B", g, c), ("B", du)], ["deter", "stoch", "u"],
          ["deter_next", "stoch_mode_next", "stoch_probs_next"], os.path.join(out_dir, "imagine.onnx"))

    def jvp(d, s, u, v):
        (dn, pn), (td, tp) = jax.jvp(lambda uu: imagine_diff(d, s, uu), (u,), (v,))
        return dn, pn, td, tp

    _save(jvp, [("B", deter), ("B", g, c), ("B", du), ("B", du)], ["deter", "stoch", "u", "v"],
          ["deter_next", "stoch_probs_next", "jvp_deter", "jvp_stoch_probs"], os.path.join(out_dir, "jvp.onnx"))
    manifest = {
        "format": "oodtool-world-model",
        "schema_version": SCHEMA_VERSION,
        "name": name or os.path.basename(os.path.normpath(final_dir)),
        "observations": [{"name": obs_name, "shape": list(obs_shape), "dtype": "float32"}],
        "latent": [{"name": "deter", "shape": [deter]}, {"name": "stoch", "shape": [g, c], "kind": "categorical"}],
        "control": {"dim": du, "low": [float(x) for x in u_low], "high": [float(x) for x in u_high]},
        "encoder": {
            "kind": "recurrent",
            "file": "observe.onnx",
            "observation_inputs": {obs_name: obs_name},
            "state_inputs": {"deter": "deter_prev", "stoch": "stoch_prev"},
            "control_input": "u_prev",
            "latent_outputs": {"deter": "deter", "stoch": "stoch_mode"},
        },
        "dynamics": {
            "file": "imagine.onnx",
            "latent_inputs": {"deter": "deter", "stoch": "stoch"},
            "control_input": "u",
            "latent_outputs": {"deter": "deter_next", "stoch": "stoch_mode_next"},
            "prior": {"stoch": {"kind": "categorical", "probs": "stoch_probs_next"}},
        },
        "jvp": {
            "file": "jvp.onnx",
            "latent_inputs": {"deter": "deter", "stoch": "stoch"},
            "control_input": "u",
            "tangent_input": "v",
            "latent_outputs": {"deter": "deter_next", "stoch": "stoch_probs_next"},
            "tangent_outputs": {"deter": "jvp_deter", "stoch": "jvp_stoch_probs"},
        },
    }
    with open(os.path.join(out_dir, "bundle.json"), "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    return manifest
