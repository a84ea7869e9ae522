//! Times one whole AffCorrs call on the CPU (ours only; not a comparison):
//! full-size DINO ViT-S/8 with random weights, a 341×256 reference with one
//! part and a 341×256 target, the reference settings (stride 4, block 11,
//! 10 / 80 / 80 clusters, 10 CRF iterations), the target's foreground from
//! DINO's saliency. Prints per-stage medians of 3 runs after a warm-up and
//! the peak RSS. Threads: rayon's pool (`RAYON_NUM_THREADS`).

use std::time::Instant;

use image::{Rgb, RgbImage};
use tog_affcorrs::dino::{Dino, DinoConfig};
use tog_affcorrs::transfer::{AffCorrs, AffCorrsConfig, Mask};

fn scene(shift: u32) -> RgbImage {
    RgbImage::from_fn(341, 256, |x, y| {
        let on = (60 + shift..260 + shift).contains(&x) && (90..170).contains(&y);
        let head = on && x > 200 + shift;
        let n = ((x * 7 + y * 13) % 23) as u8;
        if head {
            Rgb([60 + n, 60, 200])
        } else if on {
            Rgb([200, 40 + n, 40])
        } else {
            Rgb([110 + n, 120, 115])
        }
    })
}

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(-1.0, |kib| kib / 1024.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    tog_nn::alloc::reuse_freed_memory();
    let dino = Dino::new(
        &DinoConfig::vit_small_patch8(),
        tog_nn::testing::RandomWeights::var_builder(),
    )?;
    let ac = AffCorrs::new(dino, AffCorrsConfig::default())?;
    let (src, tgt) = (scene(0), scene(20));
    let part = Mask::new(
        341,
        256,
        (0..256u32)
            .flat_map(|y| (0..341u32).map(move |x| x > 200 && x < 260 && (90..170).contains(&y)))
            .collect(),
    )?;
    let mut t = [Vec::new(), Vec::new(), Vec::new()];
    for run in 0..4 {
        let a = Instant::now();
        let s = ac.features(&src, false)?;
        let b = Instant::now();
        let g = ac.features(&tgt, true)?;
        let c = Instant::now();
        let out = ac.transfer(&s, std::slice::from_ref(&part), &g, None)?;
        let d = Instant::now();
        if run == 0 {
            eprintln!(
                "part pixels {}, diagnostics {:?}",
                out.parts[0].count(),
                out.diagnostics
            );
            continue;
        }
        t[0].push((b - a).as_secs_f64());
        t[1].push((c - b).as_secs_f64());
        t[2].push((d - c).as_secs_f64());
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (fs, ft, tr) = (med(&mut t[0]), med(&mut t[1]), med(&mut t[2]));
    println!(
        "{{\"threads\":{},\"source_features_s\":{fs:.3},\"target_features_s\":{ft:.3},\"clusters_matching_crf_s\":{tr:.3},\"whole_s\":{:.3},\"peak_rss_mib\":{:.0}}}",
        rayon::current_num_threads(),
        fs + ft + tr,
        peak_rss_mib()
    );
    Ok(())
}
