"""Export a world model as an oodtool bundle, from JAX or from PyTorch.

A bundle is a folder with `bundle.json` (the manifest, documented in
host/WORLD_MODELS.md) and ONNX graphs, all with a dynamic batch dimension
first:

- encoder   obs -> z                         (Markov encoder)
- dynamics  (z, u) -> z_pred
- jvp       (z, u, v) -> (z_pred, J_u F(z, u) v): JAX bundles only

From JAX (jax2onnx), pure functions with their parameters closed over:

    from oodtool_export import export_markov_bundle
    export_markov_bundle("my_bundle", encoder=enc_fn, dynamics=dyn_fn,
                         obs_shape=(64,), dz=32, du=2, u_low=[-1, -1], u_high=[1, 1])

where `enc_fn(obs[B, ...]) -> z[B, dz]` and `dyn_fn(z[B, dz], u[B, du]) -> z_pred[B, dz]`.

From PyTorch (torch.onnx.export), `torch.nn.Module`s with those forwards:

    from oodtool_export import export_torch_markov_bundle
    export_torch_markov_bundle("my_bundle", encoder=enc_module, dynamics=dyn_module,
                               obs_shape=(64,), dz=32, du=2, u_low=[-1, -1], u_high=[1, 1])

A PyTorch bundle has no JVP graph: `torch.func.jvp` (and forward-mode
`torch.autograd.forward_ad`) fix the batch dimension when torch.export
traces them (torch 2.15: "You marked B as dynamic but your code specialized
it to be a constant"), and the TorchScript exporter fails on them, so
`oodtool sensitivity` takes central finite differences of the dynamics
graph instead. Recurrent PyTorch models are not covered yet.

Every graph is checked before the bundle is left in place: it must load in
ONNX Runtime and agree with the source model on random inputs (batches of 3
and 1, so that a batch size fixed in the graph is caught). Otherwise
`ExportError` names the graph, the worst difference and the likely cause,
and no bundle is written (the export is staged beside `out_dir` and renamed
in). Known ways real exports break:

- JAX: `jnp.maximum(1, x)` (an int and a float) becomes an ONNX `Max` with
  mixed int32/float operands, which ONNX Runtime refuses to load: write
  `jnp.maximum(1.0, x)`.
- JAX: a `jax.custom_vjp` function in the dynamics has no forward-mode rule,
  so `jax.jvp` (the JVP graph) fails: give it a `jax.custom_jvp` instead (or
  express it with primitives JAX differentiates), and keep the custom_vjp
  for training only.
- PyTorch: a forward that fixes the batch size (`x.view(3, -1)`, or
  `torch.func.jvp`/`vmap` inside the module) cannot be exported with a
  dynamic batch: write `x.reshape(x.shape[0], -1)`.
- PyTorch: Python control flow on tensor values (`if x.sum() > 0`) cannot
  be traced: use `torch.where`.

The JAX and PyTorch halves import their framework only when called, so each
works in an environment that has only its own.
"""

import contextlib
import json
import os
import shutil

import numpy as np

SCHEMA_VERSION = 1
# ONNX Runtime's float32 kernels may reorder sums: agreement within this.
RTOL, ATOL = 1e-4, 1e-5


class ExportError(RuntimeError):
    """A graph that does not convert, does not load in ONNX Runtime, or does
    not agree with the source model."""


def _hint(text):
    if "Max" in text or "Min" in text:
        return (" Likely cause: jnp.maximum/jnp.minimum with an int and a float operand (jnp.maximum(1, x));"
                " write jnp.maximum(1.0, x).")
    if "custom_vjp" in text or "forward-mode" in text or "custom_lin" in text:
        return (" Likely cause: a jax.custom_vjp function, which has no forward-mode (JVP) rule; give it a"
                " jax.custom_jvp, or export a version without the custom_vjp.")
    if "specialized it to be a constant" in text or "Constraints violated" in text:
        return (" Likely cause: the forward fixes the batch size (x.view(3, -1), or torch.func.jvp/vmap inside"
                " the module); keep the first dimension symbolic: x.reshape(x.shape[0], -1).")
    if "data-dependent" in text or "data dependent" in text:
        return (" Likely cause: Python control flow on tensor values (if x.sum() > 0); write it with"
                " torch.where.")
    if "Got invalid dimensions" in text:
        return " Likely cause: a batch size fixed in the graph; the bundle's graphs need a dynamic first dimension."
    return ""


def _first_line(e):
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def _example(tail, dtype, rng, batch):
    """A random batch for one input: uint8 pixels or standard normals."""
    if np.dtype(dtype) == np.uint8:
        return rng.integers(0, 256, size=(batch,) + tail, dtype=np.uint8)
    return rng.standard_normal((batch,) + tail).astype(np.float32)


def _check(source, inputs, input_names, output_names, path, framework="JAX", batches=(3, 1)):
    """Loads the graph at `path` in ONNX Runtime and compares it with
    `source` (numpy arrays in, arrays out) on random inputs at each batch
    size. `inputs` are (shape without the batch, numpy dtype) pairs."""
    import onnxruntime as ort

    graph = os.path.basename(path)
    try:
        session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    except Exception as e:  # noqa: BLE001 - any load failure is the export's fault
        raise ExportError(f"{graph}: ONNX Runtime cannot load the graph: {e}.{_hint(str(e))}") from e
    rng = np.random.default_rng(0)
    for batch in batches:
        args = [_example(tail, dtype, rng, batch) for tail, dtype in inputs]
        try:
            want = source(*args)
        except Exception as e:  # noqa: BLE001
            hint = _hint(str(e))
            if not hint and batch != batches[0]:
                hint = _hint("specialized it to be a constant")  # it ran at the first batch size
            raise ExportError(f"{graph}: the {framework} model fails on example inputs (a batch of {batch}):"
                              f" {_first_line(e)}.{hint}") from e
        want = want if isinstance(want, (tuple, list)) else (want,)
        try:
            got = session.run(output_names, dict(zip(input_names, args)))
        except Exception as e:  # noqa: BLE001
            raise ExportError(f"{graph}: ONNX Runtime cannot run the graph on a batch of {batch}: "
                              f"{_first_line(e)}.{_hint(str(e))}") from e
        for name, w, g in zip(output_names, want, got):
            w = np.asarray(w, np.float64)
            g = np.asarray(g, np.float64)
            if w.shape != g.shape:
                raise ExportError(f"{graph}: output `{name}` has shape {g.shape} in ONNX Runtime, {w.shape} in"
                                  f" {framework}")
            if not np.allclose(g, w, rtol=RTOL, atol=ATOL):
                worst = float(np.max(np.abs(g - w)))
                raise ExportError(
                    f"{graph}: output `{name}` differs from {framework} by up to {worst:.3g} on a batch of {batch}"
                    f" (tolerance rtol {RTOL}, atol {ATOL}): an op the converter translates with other semantics,"
                    " a dtype the graph truncates, or a forward that behaves differently while it is exported")


def _jax_inputs(specs):
    """(tail, dtype) pairs and the batch sizes to check for jax2onnx input
    specs: a shape tuple with the batch first (float32), or a
    ShapeDtypeStruct (uint8 observations); an int batch is checked alone."""
    pairs, fixed = [], None
    for spec in specs:
        shape = tuple(spec.shape) if hasattr(spec, "dtype") else tuple(spec)
        pairs.append((shape[1:], np.dtype(spec.dtype) if hasattr(spec, "dtype") else np.dtype(np.float32)))
        if isinstance(shape[0], int):
            fixed = shape[0]
    return pairs, ((fixed,) if fixed is not None else (3, 1))


def _save(fn, inputs, input_names, output_names, path):
    import jax.numpy as jnp
    from jax2onnx import to_onnx

    try:
        model = to_onnx(fn, inputs, input_names=input_names, output_names=output_names,
                        model_name=os.path.basename(path))
    except Exception as e:  # noqa: BLE001
        raise ExportError(f"{os.path.basename(path)}: jax2onnx cannot convert it: {e}.{_hint(str(e))}") from e
    with open(path, "wb") as f:
        f.write(model.SerializeToString())
    pairs, batches = _jax_inputs(inputs)
    _check(lambda *a: fn(*[jnp.asarray(x) for x in a]), pairs, input_names, output_names, path, "JAX", batches)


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

    import jax

    def jvp(z, u, v):
        return jax.jvp(lambda uu: dynamics(z, uu), (u,), (v,))

    return jvp


def _obs_spec(obs_shape, obs_dtype):
    """The encoder's input spec: a shape tuple for float32 (as before), a
    ShapeDtypeStruct with a symbolic batch dimension for uint8."""
    if obs_dtype == "float32":
        return ("B",) + tuple(obs_shape)
    if obs_dtype == "uint8":
        import jax
        import jax.numpy as jnp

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
    return _write_markov_manifest(out_dir, final_dir, name, obs_name, obs_shape, obs_dtype, dz, du, u_low, u_high,
                                  gaussian_prior=prior_std is not None, jvp=True)


def _manifest(final_dir, name, obs_name, obs_shape, obs_dtype, latent, du, u_low, u_high, **graphs):
    """A bundle manifest: the fields every kind shares, then `latent` and the graphs in the order given."""
    return {
        "format": "oodtool-world-model",
        "schema_version": SCHEMA_VERSION,
        "name": name or os.path.basename(os.path.normpath(final_dir)),
        "observations": [{"name": obs_name, "shape": list(obs_shape), "dtype": obs_dtype}],
        "latent": latent,
        "control": {"dim": du, "low": [float(x) for x in u_low], "high": [float(x) for x in u_high]},
        **graphs,
    }


def _write_manifest(out_dir, manifest):
    with open(os.path.join(out_dir, "bundle.json"), "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    return manifest


def _jvp_of_two(fn):
    """(deter, stoch, u, v) -> fn's two outputs and their derivatives along v in u, the recurrent JVP graph."""
    import jax

    def jvp(d, s, u, v):
        (a, b), (ta, tb) = jax.jvp(lambda uu: fn(d, s, uu), (u,), (v,))
        return a, b, ta, tb

    return jvp


def _write_markov_manifest(out_dir, final_dir, name, obs_name, obs_shape, obs_dtype, dz, du, u_low, u_high,
                           gaussian_prior, jvp):
    manifest = _manifest(
        final_dir, name, obs_name, obs_shape, obs_dtype, [{"name": "z", "shape": [dz]}], du, u_low, u_high,
        encoder={
            "kind": "markov",
            "file": "encoder.onnx",
            "observation_inputs": {obs_name: obs_name},
            "latent_outputs": {"z": "z"},
        },
        dynamics={
            "file": "dynamics.onnx",
            "latent_inputs": {"z": "z"},
            "control_input": "u",
            "latent_outputs": {"z": "z_pred"},
            **({"prior": {"z": {"kind": "gaussian", "mean": "z_pred", "std": "z_std"}}} if gaussian_prior else {}),
        },
    )
    if jvp:
        manifest["jvp"] = {
            "file": "jvp.onnx",
            "latent_inputs": {"z": "z"},
            "control_input": "u",
            "tangent_input": "v",
            "latent_outputs": {"z": "z_pred"},
            "tangent_outputs": {"z": "jvp"},
        }
    return _write_manifest(out_dir, manifest)


def export_torch_markov_bundle(out_dir, *, encoder, dynamics, obs_shape, dz, du, u_low, u_high, name=None,
                               obs_name="obs", obs_dtype="float32"):
    """Export a Markov PyTorch world model: `encoder` and `dynamics` are
    `torch.nn.Module`s with `forward(obs[B, ...]) -> z[B, dz]` and
    `forward(z[B, dz], u[B, du]) -> z_pred[B, dz]`, exported in eval mode
    with torch.onnx's dynamo exporter and a dynamic batch dimension. No JVP
    graph (see the module's docstring): `sensitivity` uses finite
    differences. `obs_dtype="uint8"` makes the encoder take uint8
    observations (scale them inside `forward`)."""
    if obs_dtype not in ("float32", "uint8"):
        raise ValueError(f"obs_dtype must be 'float32' or 'uint8', not {obs_dtype!r}")
    with _staged(out_dir) as stage:
        obs = (tuple(obs_shape), np.uint8 if obs_dtype == "uint8" else np.float32)
        _save_torch(encoder, [obs], [obs_name], ["z"], os.path.join(stage, "encoder.onnx"))
        _save_torch(dynamics, [((dz,), np.float32), ((du,), np.float32)], ["z", "u"], ["z_pred"],
                    os.path.join(stage, "dynamics.onnx"))
        return _write_markov_manifest(stage, out_dir, name, obs_name, obs_shape, obs_dtype, dz, du, u_low, u_high,
                                      gaussian_prior=False, jvp=False)


def _strip_trace_metadata(path):
    """Drops the exporter's `pkg.torch.*` metadata (source stack traces with
    the exporting machine's file paths, FX node dumps, export signatures)
    from every node, function, value and initializer, so that the graph is
    the same wherever it was exported from. Module scope names (the
    `namespace` entries) stay."""
    import onnx

    model = onnx.load(path)

    def keep(props):
        kept = [p for p in props if not p.key.startswith("pkg.torch.")]
        del props[:]
        props.extend(kept)

    def clean_nodes(nodes):
        for node in nodes:
            keep(node.metadata_props)
            node.doc_string = ""
            for attr in node.attribute:
                if attr.type == onnx.AttributeProto.GRAPH:
                    clean_graph(attr.g)
                for g in attr.graphs:
                    clean_graph(g)

    def clean_graph(graph):
        keep(graph.metadata_props)
        for values in (graph.input, graph.output, graph.value_info, graph.initializer):
            for v in values:
                keep(v.metadata_props)
        clean_nodes(graph.node)

    keep(model.metadata_props)
    clean_graph(model.graph)
    for fn in model.functions:
        keep(fn.metadata_props)
        clean_nodes(fn.node)
    onnx.save(model, path)


def _save_torch(module, inputs, input_names, output_names, path):
    """Exports `module` in eval mode and checks the graph; the module's own
    mode is restored afterwards, so a training loop can export mid-run."""
    import torch

    graph = os.path.basename(path)
    was_training = module.training
    module.eval()
    try:
        _export_torch(module, inputs, input_names, output_names, path, graph, torch)
    finally:
        module.train(was_training)


def _export_torch(module, inputs, input_names, output_names, path, graph, torch):
    import logging
    import warnings

    example = tuple(torch.from_numpy(_example(tail, dtype, np.random.default_rng(1), 3)) for tail, dtype in inputs)
    batch = torch.export.Dim("batch", min=1)
    # The exporter logs each step and every torchvision op it skips; an
    # export error is raised, so its progress lines only hide the result.
    quiet = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._dynamo", "torch.fx")]
    levels = [q.level for q in quiet]
    for q in quiet:
        q.setLevel(logging.ERROR)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*axis name.*will not be used")
            warnings.filterwarnings("ignore", message=".*torch.jit.script. is deprecated")
            torch.onnx.export(module, example, path, input_names=input_names, output_names=output_names,
                              dynamic_shapes=tuple({0: batch} for _ in example), dynamo=True, external_data=False,
                              verbose=False)
    except Exception as e:  # noqa: BLE001
        raise ExportError(f"{graph}: torch.onnx.export cannot convert it: {_first_line(e)}.{_hint(str(e))}") from e
    finally:
        for q, level in zip(quiet, levels):
            q.setLevel(level)
    _strip_trace_metadata(path)

    def source(*args):
        with torch.no_grad():
            out = module(*[torch.from_numpy(a) for a in args])
        return tuple(o.numpy() for o in out) if isinstance(out, (tuple, list)) else out.numpy()

    _check(source, inputs, input_names, output_names, path, "PyTorch")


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


def export_recurrent_gaussian_bundle(out_dir, *, observe, imagine, obs_shape, deter, stoch, du, u_low, u_high,
                                     name=None, obs_name="obs", obs_dtype="float32"):
    """Export a recurrent model whose stochastic part is a vector (a Gaussian's mean), deter first.

    - observe(deter_prev, stoch_prev, u_prev, obs) -> (deter, stoch): the posterior step, its mean carried;
    - imagine(deter, stoch, u) -> (deter_next, stoch_next): the prior step's mean, differentiable, so the JVP
      graph is taken on it directly.
    """
    import jax
    import jax.numpy as jnp

    with _staged(out_dir) as stage:
        obs_spec = _obs_spec(obs_shape, obs_dtype)
        # One batch symbol for every input of a graph: a uint8 observation's spec carries its own.
        vec = ((lambda n: ("B", n)) if obs_dtype == "float32" else
               (lambda n: jax.ShapeDtypeStruct((obs_spec.shape[0], n), jnp.float32)))
        _save(observe, [vec(deter), vec(stoch), vec(du), obs_spec], ["deter_prev", "stoch_prev", "u_prev", obs_name],
              ["deter", "stoch"], os.path.join(stage, "observe.onnx"))
        _save(imagine, [("B", deter), ("B", stoch), ("B", du)], ["deter", "stoch", "u"], ["deter_next", "stoch_next"],
              os.path.join(stage, "imagine.onnx"))
        _save(_jvp_of_two(imagine), [("B", deter), ("B", stoch), ("B", du), ("B", du)], ["deter", "stoch", "u", "v"],
              ["deter_next", "stoch_next", "jvp_deter", "jvp_stoch"], os.path.join(stage, "jvp.onnx"))
        parts = {"deter": "deter", "stoch": "stoch"}
        nexts = {"deter": "deter_next", "stoch": "stoch_next"}
        manifest = _manifest(
            out_dir, name, obs_name, obs_shape, obs_dtype,
            [{"name": "deter", "shape": [deter]}, {"name": "stoch", "shape": [stoch]}], du, u_low, u_high,
            encoder={"kind": "recurrent", "file": "observe.onnx", "observation_inputs": {obs_name: obs_name},
                     "state_inputs": {"deter": "deter_prev", "stoch": "stoch_prev"}, "control_input": "u_prev",
                     "latent_outputs": parts},
            dynamics={"file": "imagine.onnx", "latent_inputs": parts, "control_input": "u", "latent_outputs": nexts},
            jvp={"file": "jvp.onnx", "latent_inputs": parts, "control_input": "u", "tangent_input": "v",
                 "latent_outputs": nexts, "tangent_outputs": {"deter": "jvp_deter", "stoch": "jvp_stoch"}})
        return _write_manifest(stage, manifest)


def _recurrent(out_dir, final_dir, observe, imagine, imagine_diff, obs_shape, deter, stoch, du, u_low, u_high, name,
               obs_name):
    g, c = stoch
    obs_spec = ("B",) + tuple(obs_shape)
    _save(observe, [("B", deter), ("B", g, c), ("B", du), obs_spec], ["deter_prev", "stoch_prev", "u_prev", obs_name],
          ["deter", "stoch_mode", "stoch_probs"], os.path.join(out_dir, "observe.onnx"))
    _save(imagine, [("B", deter), ("B", g, c), ("B", du)], ["deter", "stoch", "u"],
          ["deter_next", "stoch_mode_next", "stoch_probs_next"], os.path.join(out_dir, "imagine.onnx"))
    _save(_jvp_of_two(imagine_diff), [("B", deter), ("B", g, c), ("B", du), ("B", du)], ["deter", "stoch", "u", "v"],
          ["deter_next", "stoch_probs_next", "jvp_deter", "jvp_stoch_probs"], os.path.join(out_dir, "jvp.onnx"))
    manifest = _manifest(
        final_dir, name, obs_name, obs_shape, "float32",
        [{"name": "deter", "shape": [deter]}, {"name": "stoch", "shape": [g, c], "kind": "categorical"}], du, u_low,
        u_high,
        encoder={
            "kind": "recurrent",
            "file": "observe.onnx",
            "observation_inputs": {obs_name: obs_name},
            "state_inputs": {"deter": "deter_prev", "stoch": "stoch_prev"},
            "control_input": "u_prev",
            "latent_outputs": {"deter": "deter", "stoch": "stoch_mode"},
        },
        dynamics={
            "file": "imagine.onnx",
            "latent_inputs": {"deter": "deter", "stoch": "stoch"},
            "control_input": "u",
            "latent_outputs": {"deter": "deter_next", "stoch": "stoch_mode_next"},
            "prior": {"stoch": {"kind": "categorical", "probs": "stoch_probs_next"}},
        },
        jvp={
            "file": "jvp.onnx",
            "latent_inputs": {"deter": "deter", "stoch": "stoch"},
            "control_input": "u",
            "tangent_input": "v",
            "latent_outputs": {"deter": "deter_next", "stoch": "stoch_probs_next"},
            "tangent_outputs": {"deter": "jvp_deter", "stoch": "jvp_stoch_probs"},
        },
    )
    return _write_manifest(out_dir, manifest)
