//! Little-endian (de)serialization of sizes, float vectors and networks, for
//! the plugins' saved states.

use crate::{Layer, Mlp};

#[derive(Default)]
pub struct Writer(pub Vec<u8>);

impl Writer {
    pub fn u64(&mut self, v: usize) {
        self.0.extend_from_slice(&(v as u64).to_le_bytes());
    }

    pub fn vec(&mut self, v: &[f32]) {
        self.u64(v.len());
        for x in v {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }

    pub fn mlp(&mut self, m: &Mlp) {
        self.u64(m.layers.len());
        for l in &m.layers {
            self.u64(l.n_in);
            self.u64(l.n_out);
            self.vec(&l.w);
            self.vec(&l.b);
        }
    }
}

/// The body after the magic tag `current`, or after `previous` (the state
/// format before it), with whether it was `current`; `None` for neither.
pub fn versioned<'a>(
    bytes: &'a [u8],
    current: &[u8; 8],
    previous: &[u8; 8],
) -> Option<(&'a [u8], bool)> {
    bytes
        .strip_prefix(current.as_slice())
        .map(|b| (b, true))
        .or_else(|| bytes.strip_prefix(previous.as_slice()).map(|b| (b, false)))
}

/// Reads what a [`Writer`] wrote; every error is "truncated or inconsistent".
pub struct Reader<'a>(pub &'a [u8]);

pub type ReadError = &'static str;

impl Reader<'_> {
    pub fn u64(&mut self) -> Result<usize, ReadError> {
        let (head, rest) = self.0.split_at_checked(8).ok_or("truncated")?;
        self.0 = rest;
        Ok(u64::from_le_bytes(head.try_into().expect("8 bytes")) as usize)
    }

    pub fn vec(&mut self) -> Result<Vec<f32>, ReadError> {
        let n = self.u64()?;
        let (head, rest) = self
            .0
            .split_at_checked(n.checked_mul(4).ok_or("truncated")?)
            .ok_or("truncated")?;
        self.0 = rest;
        Ok(head
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect())
    }

    pub fn mlp(&mut self) -> Result<Mlp, ReadError> {
        let n_layers = self.u64()?;
        let mut layers = Vec::with_capacity(n_layers.min(64));
        for _ in 0..n_layers {
            let (n_in, n_out) = (self.u64()?, self.u64()?);
            let (w, b) = (self.vec()?, self.vec()?);
            if n_in.checked_mul(n_out) != Some(w.len()) || b.len() != n_out {
                return Err("a layer of inconsistent size");
            }
            if layers.last().is_some_and(|p: &Layer| p.n_out != n_in) {
                return Err(
                    "layers that do not chain (one's outputs are not the next one's inputs)",
                );
            }
            layers.push(Layer { n_in, n_out, w, b });
        }
        if layers.is_empty() {
            return Err("a network with no layers");
        }
        Ok(Mlp { layers })
    }

    /// The novelty amount of `oodtool_mlp::columns`, one finite,
    /// non-negative number, where the state has one (`present`), else 0.
    pub fn novelty(&mut self, present: bool) -> Result<f32, ReadError> {
        if !present {
            return Ok(0.0);
        }
        match self.vec()?.as_slice() {
            [v] if v.is_finite() && *v >= 0.0 => Ok(*v),
            _ => Err("the novelty amount is not one finite, non-negative number"),
        }
    }

    pub fn finished(&self) -> bool {
        self.0.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_state_versions_read_and_the_novelty_amount_is_checked() {
        let mut w = Writer(b"NEWSTATE".to_vec());
        w.vec(&[2.5]);
        let (body, current) = versioned(&w.0, b"NEWSTATE", b"OLDSTATE").unwrap();
        assert!(current);
        assert_eq!(Reader(body).novelty(true), Ok(2.5));
        let (body, current) = versioned(b"OLDSTATErest", b"NEWSTATE", b"OLDSTATE").unwrap();
        assert!(!current);
        assert_eq!(Reader(body).novelty(false), Ok(0.0));
        assert!(versioned(b"OTHER...", b"NEWSTATE", b"OLDSTATE").is_none());
        let mut bad = Writer(Vec::new());
        bad.vec(&[f32::NAN]);
        assert!(Reader(&bad.0).novelty(true).is_err());
    }
}
