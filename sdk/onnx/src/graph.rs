//! Building a float32 ONNX graph in code: named values, weight
//! initializers, nodes, and the dense layers of an MLP. Opset 17.

use onnx_protobuf::{
    attribute_proto::AttributeType, tensor_proto::DataType, tensor_shape_proto, type_proto,
    AttributeProto, GraphProto, Message, ModelProto, NodeProto, OperatorSetIdProto, TensorProto,
    TensorShapeProto, TypeProto, ValueInfoProto,
};

const OPSET: i64 = 17;
const IR_VERSION: i64 = 8;

/// A named value of the graph under construction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Value(String);

impl Value {
    pub fn name(&self) -> &str {
        &self.0
    }
}

#[derive(Debug, Default)]
pub struct Graph {
    proto: GraphProto,
    counter: usize,
}

/// A dimension of a graph input or output: fixed, or named (e.g. the batch).
pub enum Dim {
    Fixed(usize),
    Named(&'static str),
}

fn value_info(name: &str, dims: &[Dim]) -> ValueInfoProto {
    let mut shape = TensorShapeProto::new();
    shape.dim = dims
        .iter()
        .map(|d| {
            let mut dim = tensor_shape_proto::Dimension::new();
            dim.value = Some(match d {
                Dim::Fixed(n) => tensor_shape_proto::dimension::Value::DimValue(*n as i64),
                Dim::Named(s) => tensor_shape_proto::dimension::Value::DimParam((*s).into()),
            });
            dim
        })
        .collect();
    let mut tensor = type_proto::Tensor::new();
    tensor.elem_type = DataType::FLOAT as i32;
    tensor.shape = Some(shape).into();
    let mut ty = TypeProto::new();
    ty.value = Some(type_proto::Value::TensorType(tensor));
    let mut info = ValueInfoProto::new();
    info.name = name.into();
    info.type_ = Some(ty).into();
    info
}

impl Graph {
    pub fn new(name: &str) -> Graph {
        let mut proto = GraphProto::new();
        proto.name = name.into();
        Graph { proto, counter: 0 }
    }

    fn fresh(&mut self, hint: &str) -> String {
        self.counter += 1;
        format!("{hint}_{}", self.counter)
    }

    pub fn input(&mut self, name: &str, dims: &[Dim]) -> Value {
        self.proto.input.push(value_info(name, dims));
        Value(name.into())
    }

    /// Marks `v` as a graph output under `name`.
    pub fn output(&mut self, v: &Value, name: &str, dims: &[Dim]) {
        self.node("Identity", &[v], &[], name);
        self.proto.output.push(value_info(name, dims));
    }

    /// A float32 constant of shape `dims`, row-major `data`.
    pub fn constant(&mut self, hint: &str, dims: &[usize], data: &[f32]) -> Value {
        assert_eq!(dims.iter().product::<usize>(), data.len());
        let mut t = TensorProto::new();
        t.name = self.fresh(hint);
        t.dims = dims.iter().map(|&d| d as i64).collect();
        t.data_type = DataType::FLOAT as i32;
        t.raw_data = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let v = Value(t.name.clone());
        self.proto.initializer.push(t);
        v
    }

    /// An int64 constant (shapes, axes).
    pub fn constant_i64(&mut self, hint: &str, data: &[i64]) -> Value {
        let mut t = TensorProto::new();
        t.name = self.fresh(hint);
        t.dims = vec![data.len() as i64];
        t.data_type = DataType::INT64 as i32;
        t.raw_data = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let v = Value(t.name.clone());
        self.proto.initializer.push(t);
        v
    }

    /// One node with integer attributes; `out` names its single output
    /// (a fresh name when empty).
    pub fn node(&mut self, op: &str, inputs: &[&Value], ints: &[(&str, i64)], out: &str) -> Value {
        let out = if out.is_empty() {
            self.fresh(&op.to_lowercase())
        } else {
            out.into()
        };
        let mut n = NodeProto::new();
        n.op_type = op.into();
        n.name = format!("{op}_{}", self.proto.node.len());
        n.input = inputs.iter().map(|v| v.0.clone()).collect();
        n.output = vec![out.clone()];
        n.attribute = ints
            .iter()
            .map(|(name, i)| {
                let mut a = AttributeProto::new();
                a.name = (*name).into();
                a.type_ = AttributeType::INT.into();
                a.i = *i;
                a
            })
            .collect();
        self.proto.node.push(n);
        Value(out)
    }

    /// Transpose with an explicit permutation.
    pub fn transpose(&mut self, x: &Value, perm: &[i64]) -> Value {
        let out = self.node("Transpose", &[x], &[], "");
        let mut a = AttributeProto::new();
        a.name = "perm".into();
        a.type_ = AttributeType::INTS.into();
        a.ints = perm.to_vec();
        self.proto
            .node
            .last_mut()
            .expect("the node just added")
            .attribute
            .push(a);
        out
    }

    pub fn op(&mut self, op: &str, inputs: &[&Value]) -> Value {
        self.node(op, inputs, &[], "")
    }

    /// x . w + b for row-major `w` [n_in, n_out].
    pub fn dense(&mut self, x: &Value, w: &[f32], b: &[f32], n_in: usize, n_out: usize) -> Value {
        let w = self.constant("w", &[n_in, n_out], w);
        let b = self.constant("b", &[n_out], b);
        let xw = self.op("MatMul", &[x, &w]);
        self.op("Add", &[&xw, &b])
    }

    /// x * sigmoid(x).
    pub fn silu(&mut self, x: &Value) -> Value {
        let s = self.op("Sigmoid", &[x]);
        self.op("Mul", &[x, &s])
    }

    /// The serialized model.
    pub fn finish(self) -> Vec<u8> {
        let mut model = ModelProto::new();
        model.ir_version = IR_VERSION;
        model.producer_name = "oodtool".into();
        let mut opset = OperatorSetIdProto::new();
        opset.version = OPSET;
        model.opset_import.push(opset);
        model.graph = Some(self.proto).into();
        model
            .write_to_bytes()
            .expect("an in-memory protobuf always serializes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ort::value::TensorRef;

    fn run(model: &[u8], inputs: Vec<(&str, Vec<usize>, Vec<f32>)>) -> Vec<f32> {
        let mut s = crate::session_from_bytes(model, 1).unwrap();
        let values: Vec<(String, ort::session::SessionInputValue<'_>)> = inputs
            .iter()
            .map(|(n, shape, data)| {
                (
                    n.to_string(),
                    TensorRef::from_array_view((shape.clone(), data.as_slice()))
                        .unwrap()
                        .into(),
                )
            })
            .collect();
        let out = s.run(values).unwrap();
        out[0].try_extract_tensor::<f32>().unwrap().1.to_vec()
    }

    #[test]
    fn dense_silu_matches_the_formula() {
        let mut g = Graph::new("t");
        let x = g.input("x", &[Dim::Named("B"), Dim::Fixed(2)]);
        let w = [1.0, -2.0, 0.5, 3.0, 0.0, 1.0];
        let h = g.dense(&x, &w, &[0.1, 0.2, -0.3], 2, 3);
        let y = g.silu(&h);
        g.output(&y, "y", &[Dim::Named("B"), Dim::Fixed(3)]);
        let x = vec![0.5, -1.0, 2.0, 0.25];
        let got = run(&g.finish(), vec![("x", vec![2, 2], x.clone())]);
        for r in 0..2 {
            for c in 0..3 {
                let pre = x[r * 2] * w[c] + x[r * 2 + 1] * w[3 + c] + [0.1, 0.2, -0.3][c];
                let want = pre / (1.0 + (-pre).exp());
                assert!((got[r * 3 + c] - want).abs() < 1e-6, "{r},{c}");
            }
        }
    }

    #[test]
    fn reduce_sum_with_axes_input() {
        let mut g = Graph::new("t");
        let x = g.input("x", &[Dim::Named("B"), Dim::Fixed(3)]);
        let axes = g.constant_i64("axes", &[1]);
        let s = g.node("ReduceSum", &[&x, &axes], &[("keepdims", 0)], "");
        g.output(&s, "s", &[Dim::Named("B")]);
        let got = run(
            &g.finish(),
            vec![("x", vec![2, 3], vec![1.0, 2.0, 3.0, -1.0, 0.0, 4.0])],
        );
        assert_eq!(got, vec![6.0, 3.0]);
    }
}
