//! Strided f32 matrix products on the `gemm` crate.
//!
//! candle's CPU matmul also ends in `gemm`, but only after its own stride
//! checks and copies; calling it directly lets the dense layers multiply
//! sub-matrices of one buffer (heads inside a fused QKV activation) in place.

use candle_core::{bail, Result};

/// A read-only view of a row/column-strided matrix inside a slice.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a> {
    /// Backing storage; element `(r, c)` is `data[r * row_stride + c * col_stride]`.
    pub data: &'a [f32],
    /// Number of rows.
    pub rows: usize,
    /// Number of columns.
    pub cols: usize,
    /// Distance between consecutive rows, in elements.
    pub row_stride: usize,
    /// Distance between consecutive columns, in elements.
    pub col_stride: usize,
}

impl<'a> MatRef<'a> {
    /// A dense row-major `rows × cols` matrix.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// The transpose of this view (no copy).
    pub fn t(self) -> Self {
        Self {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
        }
    }

    fn check(&self, what: &str) -> Result<()> {
        if self.rows == 0 || self.cols == 0 {
            return Ok(());
        }
        let last = (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride;
        if last >= self.data.len() {
            bail!(
                "{what}: {}x{} view with strides ({}, {}) needs {} elements, slice has {}",
                self.rows,
                self.cols,
                self.row_stride,
                self.col_stride,
                last + 1,
                self.data.len()
            );
        }
        Ok(())
    }
}

/// How many threads a product may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Threads {
    /// Run on the calling thread (use inside an outer parallel loop).
    Single,
    /// Split the product over rayon's pool.
    Pool,
}

/// `dst = (accumulate ? dst : 0) + lhs · rhs`, with `dst` row-major
/// (`lhs.rows × rhs.cols`, row stride `dst_row_stride`).
///
/// Errors when the shapes disagree or a view reaches past its slice.
pub fn matmul(
    dst: &mut [f32],
    dst_row_stride: usize,
    accumulate: bool,
    lhs: MatRef<'_>,
    rhs: MatRef<'_>,
    threads: Threads,
) -> Result<()> {
    if lhs.cols != rhs.rows {
        bail!(
            "matmul: lhs is {}x{}, rhs is {}x{}",
            lhs.rows,
            lhs.cols,
            rhs.rows,
            rhs.cols
        );
    }
    lhs.check("matmul lhs")?;
    rhs.check("matmul rhs")?;
    let (m, n, k) = (lhs.rows, rhs.cols, lhs.cols);
    if m == 0 || n == 0 {
        return Ok(());
    }
    if n > dst_row_stride || (m - 1) * dst_row_stride + n > dst.len() {
        bail!("matmul: destination of {} elements cannot hold {m}x{n} with row stride {dst_row_stride}", dst.len());
    }
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                dst[r * dst_row_stride..r * dst_row_stride + n].fill(0.0);
            }
        }
        return Ok(());
    }
    let parallelism = match threads {
        Threads::Single => gemm::Parallelism::None,
        Threads::Pool => match rayon::current_num_threads() {
            0 | 1 => gemm::Parallelism::None,
            t => gemm::Parallelism::Rayon(t),
        },
    };
    // SAFETY: every view was bounds-checked above for the (m, n, k) the call
    // reads or writes, `dst` is exclusively borrowed and cannot alias the
    // shared `lhs`/`rhs` slices.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_row_stride as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.data.as_ptr(),
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    #[test]
    fn matches_naive_product_including_transposed_views() {
        let (m, k, n) = (37, 19, 23);
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 7) % 13) as f32 - 6.0).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 5) % 11) as f32 - 5.0).collect();
        let want = naive(&a, &b, m, k, n);
        let mut got = vec![1.0; m * n];
        matmul(
            &mut got,
            n,
            false,
            MatRef::row_major(&a, m, k),
            MatRef::row_major(&b, k, n),
            Threads::Pool,
        )
        .unwrap();
        assert_eq!(got, want);
        // b stored transposed (n x k) and viewed through .t()
        let bt: Vec<f32> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
        let mut acc = vec![2.0; m * n];
        matmul(
            &mut acc,
            n,
            true,
            MatRef::row_major(&a, m, k),
            MatRef::row_major(&bt, n, k).t(),
            Threads::Single,
        )
        .unwrap();
        let want2: Vec<f32> = want.iter().map(|v| v + 2.0).collect();
        assert_eq!(acc, want2);
    }

    #[test]
    fn rejects_out_of_bounds_views() {
        let a = vec![0.0; 10];
        let mut d = vec![0.0; 4];
        let v = MatRef {
            data: &a,
            rows: 2,
            cols: 6,
            row_stride: 6,
            col_stride: 1,
        };
        assert!(matmul(
            &mut d,
            2,
            false,
            v,
            MatRef::row_major(&a, 6, 1),
            Threads::Single
        )
        .is_err());
    }
}
