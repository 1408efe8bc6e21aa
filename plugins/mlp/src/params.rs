//! The same network as candle variables, for training with autodiff.

use candle_core::{Device, Tensor, Var};
use candle_nn::{AdamW, ParamsAdamW};

use crate::{Layer, Mlp};

/// One `Var` pair (weights [n_in, n_out], bias [n_out]) per layer.
pub struct Params {
    vars: Vec<(Var, Var)>,
}

impl Params {
    pub fn new(mlp: &Mlp, dev: &Device) -> candle_core::Result<Params> {
        let vars = mlp
            .layers
            .iter()
            .map(|l| {
                Ok((
                    Var::from_slice(&l.w, (l.n_in, l.n_out), dev)?,
                    Var::from_slice(&l.b, l.n_out, dev)?,
                ))
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Params { vars })
    }

    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let last = self.vars.len() - 1;
        let mut h = x.clone();
        for (i, (w, b)) in self.vars.iter().enumerate() {
            h = h.matmul(w.as_tensor())?.broadcast_add(b.as_tensor())?;
            if i < last {
                h = h.silu()?;
            }
        }
        Ok(h)
    }

    pub fn to_mlp(&self) -> candle_core::Result<Mlp> {
        let layers = self
            .vars
            .iter()
            .map(|(w, b)| {
                let (n_in, n_out) = w.as_tensor().dims2()?;
                Ok(Layer {
                    n_in,
                    n_out,
                    w: w.as_tensor().flatten_all()?.to_vec1()?,
                    b: b.as_tensor().to_vec1()?,
                })
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Mlp { layers })
    }

    pub fn all(&self) -> Vec<Var> {
        self.vars
            .iter()
            .flat_map(|(w, b)| [w.clone(), b.clone()])
            .collect()
    }

    /// AdamW over every parameter, without weight decay.
    pub fn optimizer(&self, learning_rate: f64) -> candle_core::Result<AdamW> {
        use candle_nn::Optimizer;
        AdamW::new(
            self.all(),
            ParamsAdamW {
                lr: learning_rate,
                weight_decay: 0.0,
                ..ParamsAdamW::default()
            },
        )
    }
}
