//! A bounds-checked front to matrixmultiply's sgemm, so that the forward
//! and backward passes hold no unsafe code of their own.

/// A matrix view: values, rows, columns and the strides between rows and
/// between columns (a transpose is the same values with the strides swapped).
#[derive(Clone, Copy)]
pub struct View<'a> {
    pub v: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

impl<'a> View<'a> {
    /// Row-major `rows` x `cols`.
    pub fn rows(v: &'a [f32], rows: usize, cols: usize) -> Self {
        View {
            v,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }

    pub fn t(self) -> Self {
        View {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }

    fn fits(&self, len: usize) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1)
                .checked_mul(self.rs)
                .zip((self.cols - 1).checked_mul(self.cs))
                .and_then(|(a, b)| a.checked_add(b))
                .is_some_and(|last| last < len)
    }
}

/// c [a.rows, b.cols] (row-major) = a . b + beta c. With beta = 0, c's old
/// values are not read.
pub fn sgemm(a: View<'_>, b: View<'_>, beta: f32, c: &mut [f32]) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "inner dimensions {k} and {}", b.rows);
    assert!(
        a.fits(a.v.len()) && b.fits(b.v.len()),
        "a view runs past its values"
    );
    assert_eq!(
        c.len(),
        m * n,
        "an output of {} values for {m} x {n}",
        c.len()
    );
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        c.iter_mut().for_each(|x| *x *= beta);
        return;
    }
    // SAFETY: the asserts above keep every index of a, b and c inside its
    // slice, and c is borrowed mutably apart from a and b.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.v.as_ptr(),
            a.rs as isize,
            a.cs as isize,
            b.v.as_ptr(),
            b.rs as isize,
            b.cs as isize,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn products_with_transposes_match_the_plain_sums() {
        let (m, k, n) = (5, 7, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.11).cos()).collect();
        let mut c = vec![1.0; m * n];
        sgemm(View::rows(&a, m, k), View::rows(&b, k, n), 0.5, &mut c);
        for i in 0..m {
            for j in 0..n {
                let want: f32 = 0.5 + (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum::<f32>();
                assert!((c[i * n + j] - want).abs() < 1e-5);
            }
        }
        // a^T a, [k, k]
        let mut g = vec![f32::NAN; k * k];
        sgemm(View::rows(&a, m, k).t(), View::rows(&a, m, k), 0.0, &mut g);
        for i in 0..k {
            for j in 0..k {
                let want: f32 = (0..m).map(|p| a[p * k + i] * a[p * k + j]).sum();
                assert!((g[i * k + j] - want).abs() < 1e-5);
            }
        }
    }

    #[test]
    #[should_panic(expected = "runs past")]
    fn a_view_longer_than_its_values_panics() {
        let a = vec![0.0; 5];
        let mut c = vec![0.0; 4];
        sgemm(View::rows(&a, 2, 3), View::rows(&a, 3, 2), 0.0, &mut c);
    }
}
