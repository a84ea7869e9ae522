//! Times `tog_nn::gemm::matmul` on transformer-sized products (GFLOP/s);
//! compare with `torch.matmul` at the same thread count.

use std::time::Instant;
use tog_nn::gemm::{matmul, MatRef, Threads};

fn main() -> candle_core::Result<()> {
    for (m, k, n) in [
        (1600usize, 768usize, 3072usize),
        (1600, 3072, 768),
        (50, 768, 2304),
        (77, 512, 2048),
    ] {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 17) as f32 * 0.01).collect();
        // weights stored (n, k) as PyTorch does, used transposed
        let w: Vec<f32> = (0..n * k).map(|i| (i % 13) as f32 * 0.01).collect();
        let mut c = vec![0.0f32; m * n];
        let mut best = f64::INFINITY;
        for _ in 0..7 {
            let s = Instant::now();
            matmul(
                &mut c,
                n,
                false,
                MatRef::row_major(&a, m, k),
                MatRef::row_major(&w, n, k).t(),
                Threads::Pool,
            )?;
            best = best.min(s.elapsed().as_secs_f64());
        }
        println!(
            "{m}x{k}x{n} W(n,k): {:.2} ms, {:.1} GFLOP/s",
            best * 1e3,
            2.0 * (m * k * n) as f64 / best / 1e9
        );
        let wt: Vec<f32> = (0..k * n).map(|i| w[(i % n) * k + i / n]).collect();
        let mut best = f64::INFINITY;
        for _ in 0..7 {
            let s = Instant::now();
            matmul(
                &mut c,
                n,
                false,
                MatRef::row_major(&a, m, k),
                MatRef::row_major(&wt, k, n),
                Threads::Pool,
            )?;
            best = best.min(s.elapsed().as_secs_f64());
        }
        println!(
            "{m}x{k}x{n} Wt(k,n): {:.2} ms, {:.1} GFLOP/s",
            best * 1e3,
            2.0 * (m * k * n) as f64 / best / 1e9
        );
    }
    Ok(())
}
