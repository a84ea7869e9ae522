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
    // SAFETY: `dst` is exclusively borrowed for the call, so nothing else
    // touches it, and it cannot alias the shared `lhs`/`rhs` slices.
    unsafe {
        matmul_raw(
            dst.as_mut_ptr(),
            dst.len(),
            dst_row_stride,
            accumulate,
            lhs,
            rhs,
            threads,
        )
    }
}

/// [`matmul`] into a destination given as a pointer and length, for callers
/// whose threads write disjoint tiles of one buffer (each tile's call sees
/// the buffer from the tile's first element on).
///
/// Errors as [`matmul`] does, bounds-checked against `dst_len`.
///
/// # Safety
/// `dst` must be valid for reads and writes of `dst_len` elements, and
/// during the call no other code may read or write the elements this product
/// writes (rows `0..lhs.rows`, columns `0..rhs.cols` at `dst_row_stride`),
/// nor may `lhs` or `rhs` overlap them.
pub unsafe fn matmul_raw(
    dst: *mut f32,
    dst_len: usize,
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
    if n > dst_row_stride || (m - 1) * dst_row_stride + n > dst_len {
        bail!("matmul: destination of {dst_len} elements cannot hold {m}x{n} with row stride {dst_row_stride}");
    }
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                // SAFETY: in bounds (checked above) and ours to write (the contract).
                unsafe { std::ptr::write_bytes(dst.add(r * dst_row_stride), 0, n) };
            }
        }
        return Ok(());
    }
    let parts = match threads {
        Threads::Single => 1,
        Threads::Pool => split_count(m, n, k),
    };
    let p = Product {
        dst,
        dst_rs: dst_row_stride,
        accumulate,
        lhs,
        rhs,
    };
    if parts <= 1 {
        // SAFETY: every view was bounds-checked above for the (m, n, k) the
        // call reads or writes; the block is ours alone (the contract).
        unsafe { p.run(0..m, 0..n) };
        return Ok(());
    }
    // Split the output into `parts` blocks of whole columns (few rows: every
    // thread then streams only its share of the weights) or of whole rows
    // (many rows), each one single-threaded `gemm` call. gemm's own rayon
    // parallelism synchronises per cache block and is 1.5–2.5× slower than
    // this on the few-row products of batch-1 transformers (50×768×2304 on
    // 2 threads: 3.8 ms vs 2.0 ms) and no faster on large ones.
    let by_cols = n >= m;
    let len = if by_cols { n } else { m };
    let step = len.div_ceil(parts).div_ceil(SPLIT_ALIGN) * SPLIT_ALIGN;
    let p = &p;
    rayon::scope(|s| {
        for start in (0..len).step_by(step) {
            let range = start..(start + step).min(len);
            s.spawn(move |_| {
                // SAFETY: as above; the blocks are disjoint rows or columns of
                // `dst`, so no two threads write the same element.
                unsafe {
                    if by_cols {
                        p.run(0..m, range)
                    } else {
                        p.run(range, 0..n)
                    }
                }
            });
        }
    });
    Ok(())
}

/// Products below this many multiply-adds stay on the calling thread: a
/// rayon spawn costs a few microseconds, as much as the product itself.
const PARALLEL_MIN_MACS: usize = 1 << 19;

/// Column/row blocks of a split product are multiples of this (one AVX-512
/// register of f32), so the micro-kernel's full tiles stay full.
const SPLIT_ALIGN: usize = 16;

/// How many blocks a pool product is split into (1: run it unsplit).
fn split_count(m: usize, n: usize, k: usize) -> usize {
    let threads = rayon::current_num_threads();
    if threads <= 1 || m.saturating_mul(n).saturating_mul(k) < PARALLEL_MIN_MACS {
        return 1;
    }
    threads.min(m.max(n).div_ceil(SPLIT_ALIGN))
}

/// One bounds-checked product, shareable with the threads that compute its blocks.
struct Product<'a> {
    dst: *mut f32,
    dst_rs: usize,
    accumulate: bool,
    lhs: MatRef<'a>,
    rhs: MatRef<'a>,
}

// SAFETY: `dst` is only written through `run` on disjoint blocks (see `matmul`);
// the views are shared reads.
unsafe impl Send for Product<'_> {}
unsafe impl Sync for Product<'_> {}

impl Product<'_> {
    /// Computes the block `rows × cols` of the product on the calling thread.
    ///
    /// # Safety
    /// The views and `dst` must have been bounds-checked for the whole product,
    /// the ranges must lie inside it, and no other thread may write this block.
    unsafe fn run(&self, rows: std::ops::Range<usize>, cols: std::ops::Range<usize>) {
        let (l, r) = (self.lhs, self.rhs);
        // SAFETY: the caller's contract (see above).
        unsafe {
            gemm::gemm(
                rows.len(),
                cols.len(),
                l.cols,
                self.dst.add(rows.start * self.dst_rs + cols.start),
                1,
                self.dst_rs as isize,
                self.accumulate,
                l.data.as_ptr().add(rows.start * l.row_stride),
                l.col_stride as isize,
                l.row_stride as isize,
                r.data.as_ptr().add(cols.start * r.col_stride),
                r.col_stride as isize,
                r.row_stride as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    }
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
    fn split_products_match_naive_by_rows_and_by_columns() {
        // Integer-valued operands: every order of summation is exact.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        for (m, k, n) in [(70, 300, 93), (301, 40, 50), (17, 2048, 33)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 7) % 13) as f32 - 6.0).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 5) % 11) as f32 - 5.0).collect();
            assert!(split_count(m, n, k) >= 1);
            let want = naive(&a, &b, m, k, n);
            // A wider destination row (stride n + 3) with a sentinel in the gap.
            let stride = n + 3;
            let mut got = vec![7.0; m * stride];
            pool.install(|| {
                assert!(split_count(m, n, k) > 1, "{m}x{k}x{n} should split");
                matmul(
                    &mut got,
                    stride,
                    true,
                    MatRef::row_major(&a, m, k),
                    MatRef::row_major(&b, k, n),
                    Threads::Pool,
                )
            })
            .unwrap();
            for r in 0..m {
                for c in 0..stride {
                    let v = got[r * stride + c];
                    if c < n {
                        assert_eq!(v, want[r * n + c] + 7.0, "{m}x{k}x{n} at ({r}, {c})");
                    } else {
                        assert_eq!(v, 7.0, "{m}x{k}x{n}: gap written at ({r}, {c})");
                    }
                }
            }
        }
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
