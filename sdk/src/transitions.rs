use crate::PluginError;

/// A borrowed batch of latent transitions `(z, u, z_pred)`, row-major.
///
/// `z` and `z_pred` hold `n * dz` values, `u` holds `n * du`.
#[derive(Debug, Clone, Copy)]
pub struct Transitions<'a> {
    n: usize,
    dz: usize,
    du: usize,
    z: &'a [f32],
    u: &'a [f32],
    z_pred: &'a [f32],
}

impl<'a> Transitions<'a> {
    /// Checks that the slices agree with the declared sizes, and that the
    /// widths are within [`crate::limits::MAX_LATENT_WIDTH`] and
    /// [`crate::limits::MAX_CONTROL_WIDTH`]: a plugin is never handed a
    /// batch wider than the SDK states it may be.
    pub fn new(
        n: usize,
        dz: usize,
        du: usize,
        z: &'a [f32],
        u: &'a [f32],
        z_pred: &'a [f32],
    ) -> Result<Self, PluginError> {
        use crate::limits::{MAX_CONTROL_WIDTH, MAX_LATENT_WIDTH};
        if dz > MAX_LATENT_WIDTH {
            return Err(PluginError::data(format!(
                "latent width Dz = {dz}: at most {MAX_LATENT_WIDTH}"
            )));
        }
        if du > MAX_CONTROL_WIDTH {
            return Err(PluginError::data(format!(
                "control width Du = {du}: at most {MAX_CONTROL_WIDTH}"
            )));
        }
        let check = |name: &str, len: usize, width: usize| {
            if Some(len) == n.checked_mul(width) {
                Ok(())
            } else {
                Err(PluginError::data(format!(
                    "`{name}` holds {len} values, expected {n} rows of {width}"
                )))
            }
        };
        check("z", z.len(), dz)?;
        check("u", u.len(), du)?;
        check("z_pred", z_pred.len(), dz)?;
        Ok(Transitions {
            n,
            dz,
            du,
            z,
            u,
            z_pred,
        })
    }

    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Latent dimension.
    pub fn dz(&self) -> usize {
        self.dz
    }

    /// Control dimension.
    pub fn du(&self) -> usize {
        self.du
    }

    pub fn z(&self) -> &'a [f32] {
        self.z
    }

    pub fn u(&self) -> &'a [f32] {
        self.u
    }

    pub fn z_pred(&self) -> &'a [f32] {
        self.z_pred
    }

    pub fn z_row(&self, i: usize) -> &'a [f32] {
        &self.z[i * self.dz..(i + 1) * self.dz]
    }

    pub fn u_row(&self, i: usize) -> &'a [f32] {
        &self.u[i * self.du..(i + 1) * self.du]
    }

    pub fn z_pred_row(&self, i: usize) -> &'a [f32] {
        &self.z_pred[i * self.dz..(i + 1) * self.dz]
    }

    /// Rows `start..end` as a batch of their own.
    pub fn slice(&self, start: usize, end: usize) -> Transitions<'a> {
        let end = end.min(self.n);
        let start = start.min(end);
        Transitions {
            n: end - start,
            dz: self.dz,
            du: self.du,
            z: &self.z[start * self.dz..end * self.dz],
            u: &self.u[start * self.du..end * self.du],
            z_pred: &self.z_pred[start * self.dz..end * self.dz],
        }
    }
}
