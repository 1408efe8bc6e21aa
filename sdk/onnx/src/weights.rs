//! Non-finite weights in a serialized ONNX model. ONNX Runtime loads and
//! runs such a graph, and it answers NaN for every input: a corrupt export
//! that would reach the planner as "this transition cannot be scored" on
//! every call, so it is refused when the model is opened instead.

use onnx_protobuf::{tensor_proto::DataType, GraphProto, Message, ModelProto, TensorProto};

/// The first tensor with NaN or infinite values (initializers, `Constant`
/// node values and the graphs nested in attributes, in file order): its
/// name and how many of its values are not finite. Tensors stored outside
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
    let bad = if t.data_type == DataType::FLOAT as i32 {
        t.float_data.iter().filter(|v| !v.is_finite()).count()
            + t.raw_data
                .chunks_exact(4)
                .filter(|c| !f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite())
                .count()
    } else if t.data_type == DataType::DOUBLE as i32 {
        t.double_data.iter().filter(|v| !v.is_finite()).count()
            + t.raw_data
                .chunks_exact(8)
                .filter(|c| {
                    let b: [u8; 8] = (*c).try_into().expect("8 bytes");
                    !f64::from_le_bytes(b).is_finite()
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
        assert!(first_nonfinite(b"not a model").is_err());
    }
}
