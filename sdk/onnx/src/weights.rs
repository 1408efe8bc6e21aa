//! Non-finite weights in a serialized ONNX model. ONNX Runtime loads and
//! runs such a graph, and it answers NaN for every input: a corrupt export
//! that would reach the planner as "this transition cannot be scored" on
//! every call, so it is refused when the model is opened instead.
//!
//! A NaN anywhere counts, and an infinity in any tensor of more than one
//! value. A scalar infinity does not: exporters write one as the identity
//! of a max or min reduction, or as a mask value (jax2onnx does for argmax).

use onnx_protobuf::{tensor_proto::DataType, GraphProto, Message, ModelProto, TensorProto};

/// The first tensor with NaN values, or infinite ones outside a scalar
/// (initializers, `Constant` node values and the graphs nested in
/// attributes, in file order): its name and how many of its values are bad. Tensors stored outside
/// the file, and types other than float and double, are not read.
pub fn first_nonfinite(model: &[u8]) -> Result<Option<(String, usize)>, String> {
    let m = ModelProto::parse_from_bytes(model).map_err(|e| format!("not an ONNX model: {e}"))?;
    Ok(m.graph.as_ref().and_then(graph))
}

fn graph(g: &GraphProto) -> Option<(String, usize)> {
    g.initializer.iter().find_map(tensor).or_else(|| {
        g.node.iter().find_map(|n| {
            n.attribute.iter().find_map(|a| {
                a.t.as_ref()
                    .and_then(tensor)
                    .or_else(|| a.tensors.iter().find_map(tensor))
                    .or_else(|| a.g.as_ref().and_then(graph))
                    .or_else(|| a.graphs.iter().find_map(graph))
            })
        })
    })
}

fn tensor(t: &TensorProto) -> Option<(String, usize)> {
    let scalar = t.dims.iter().product::<i64>() <= 1;
    let bad = |v: f64| v.is_nan() || (v.is_infinite() && !scalar);
    let bad = if t.data_type == DataType::FLOAT as i32 {
        t.float_data.iter().filter(|v| bad(f64::from(**v))).count()
            + t.raw_data
                .chunks_exact(4)
                .filter(|c| bad(f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]]))))
                .count()
    } else if t.data_type == DataType::DOUBLE as i32 {
        t.double_data.iter().filter(|v| bad(**v)).count()
            + t.raw_data
                .chunks_exact(8)
                .filter(|c| {
                    let b: [u8; 8] = (*c).try_into().expect("8 bytes");
                    bad(f64::from_le_bytes(b))
                })
                .count()
    } else {
        0
    };
    (bad > 0).then(|| (t.name.clone(), bad))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Dim, Graph};

    #[test]
    fn a_nan_weight_is_found_by_name() {
        let build = |w: f32| {
            let mut g = Graph::new("t");
            let x = g.input("x", &[Dim::Named("B"), Dim::Fixed(2)]);
            let y = g.dense(&x, &[1.0, w, 0.5, 2.0], &[0.0, 0.0], 2, 2);
            g.output(&y, "y", &[Dim::Named("B"), Dim::Fixed(2)]);
            g.finish()
        };
        assert_eq!(first_nonfinite(&build(3.0)).unwrap(), None);
        let (name, count) = first_nonfinite(&build(f32::NAN)).unwrap().unwrap();
        assert_eq!(count, 1);
        assert!(!name.is_empty());
        assert!(first_nonfinite(&build(f32::INFINITY)).unwrap().is_some());
        assert!(first_nonfinite(b"not a model").is_err());
        // A scalar infinity (a reduction's identity) is no weight.
        let mut g = Graph::new("t");
        let x = g.input("x", &[Dim::Named("B"), Dim::Fixed(1)]);
        let c = g.constant("neg_inf", &[], &[f32::NEG_INFINITY]);
        let y = g.op("Max", &[&x, &c]);
        g.output(&y, "y", &[Dim::Named("B"), Dim::Fixed(1)]);
        assert_eq!(first_nonfinite(&g.finish()).unwrap(), None);
    }
}
