"""Where the time of fm's proxy score goes in ONNX Runtime: builds the graph
the fm plugin builds (plugins/fm/src/graph.rs: L unrolled Euler steps of a
SiLU MLP, the (z, u) part of the first layer computed once), with random
weights of the bench's shapes, and runs it under ONNX Runtime's profiler,
one intra-op thread, as one of the plugin's row-split sessions does.

    python models/profile_fm_graph.py [ROWS]   (default 512: half the bench's batch of 1024)

Prints the median time of a call, the GFLOP/s it reaches, the share of the
time by kernel type, and the operations left after ONNX Runtime's graph
optimizations.
"""

import collections
import json
import os
import sys
import tempfile
import time

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

DZ, DC, WIDTH, STEPS = 64, 66, 256, 10
CALLS = 20


def proxy_graph(rng):
    nodes, inits = [], []
    count = collections.Counter()

    def const(name, a):
        inits.append(numpy_helper.from_array(np.asarray(a, np.float32), name))
        return name

    def op(kind, inputs, **attrs):
        count[kind] += 1
        out = f"{kind}_{count[kind]}"
        nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def silu(x):
        return op("Mul", [x, op("Sigmoid", [x])])

    w_y = const("w_y", rng.normal(size=(DZ, WIDTH)) * 0.1)
    w_c = const("w_c", rng.normal(size=(DC, WIDTH)) * 0.1)
    c_part = op("Add", [op("MatMul", ["c", w_c]), const("b_first", np.zeros(WIDTH))])
    sizes = [(WIDTH, WIDTH), (WIDTH, WIDTH), (WIDTH, DZ)]
    layers = [
        (const(f"w{i}", rng.normal(size=s) / np.sqrt(s[0])), const(f"b{i}", np.zeros(s[1])))
        for i, s in enumerate(sizes)
    ]
    y = "y"
    for step in range(STEPS):
        shift = const(f"s_w{step}", rng.normal(size=WIDTH) * 0.01)
        x = silu(op("Add", [op("MatMul", [y, w_y]), op("Add", [c_part, shift])]))
        for i, (w, b) in enumerate(layers):
            x = op("Add", [op("MatMul", [x, w]), b])
            if i + 1 < len(layers):
                x = silu(x)
        y = op("Add", [y, x])
    axes = numpy_helper.from_array(np.array([1], np.int64), "axes")
    inits.append(axes)
    total = op("ReduceSum", [op("Mul", [y, y]), "axes"], keepdims=0)
    graph = helper.make_graph(
        nodes,
        "fm_proxy",
        [
            helper.make_tensor_value_info("y", TensorProto.FLOAT, ["B", DZ]),
            helper.make_tensor_value_info("c", TensorProto.FLOAT, ["B", DC]),
        ],
        [helper.make_tensor_value_info(total, TensorProto.FLOAT, ["B"])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model


def main():
    rows = int(sys.argv[1]) if len(sys.argv) > 1 else 512
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        source, optimized = os.path.join(tmp, "fm.onnx"), os.path.join(tmp, "opt.onnx")
        onnx.save(proxy_graph(rng), source)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.enable_profiling = True
        opts.profile_file_prefix = os.path.join(tmp, "profile")
        opts.optimized_model_filepath = optimized
        opts.log_severity_level = 3
        sess = ort.InferenceSession(source, opts, providers=["CPUExecutionProvider"])
        feed = {
            "y": rng.normal(size=(rows, DZ)).astype(np.float32),
            "c": rng.normal(size=(rows, DC)).astype(np.float32),
        }
        for _ in range(5):
            sess.run(None, feed)
        times = []
        for _ in range(CALLS):
            t = time.perf_counter()
            sess.run(None, feed)
            times.append(time.perf_counter() - t)
        events = json.load(open(sess.end_profiling()))
        kept = collections.Counter(n.op_type for n in onnx.load(optimized).graph.node)
    median = float(np.median(times))
    flop = 2 * rows * STEPS * (2 * DZ * WIDTH + 2 * WIDTH * WIDTH)
    print(f"{rows} rows, one thread: median {median * 1e3:.1f} ms, {flop / median / 1e9:.0f} GFLOP/s")
    by_kind = collections.Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            by_kind[e["args"]["op_name"]] += e["dur"]
    total = sum(by_kind.values())
    for kind, us in by_kind.most_common():
        print(f"  {kind:<12} {100 * us / total:5.1f}% of the kernels' time")
    print("after graph optimization:", dict(kept))


if __name__ == "__main__":
    main()
