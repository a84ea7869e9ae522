//! Benchmark server for tools/bench/affcorrs_vs_reference.py (not a test):
//! AffCorrs with the reference settings on given weights and images, one
//! timed stage per stdin line, so the driver can alternate ours and the
//! reference pair by pair.
//!
//! Usage: `affcorrs_server WEIGHTS.safetensors SRC.png TGT.png PART.png`
//! (full-size ViT-S/8 in timm / torch-hub names). Commands: `dino` (stride-4
//! forward of the loaded target to block 11, keys + CLS attention),
//! `descriptors` (head interleaving + log-binning of those keys), `kmeans`
//! (the target's 80 foreground and 80 background clusters and the part's 10),
//! `crf` (10 mean-field iterations on the part's unary), `whole` (both
//! images' features, clustering, matching, CRF), `info` (SIMD path,
//! threads), `mem` (peak RSS), `quit`.
//! Each answer is one JSON line.

use std::io::{BufRead, Write};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use tog_affcorrs::crf::DenseCrf2d;
use tog_affcorrs::descriptor::{interleave_heads, log_bin};
use tog_affcorrs::dino::{AttentionProbs, BlockTap, Dino, DinoConfig};
use tog_affcorrs::kmeans::{cosine_kmeans, KMeansConfig};
use tog_affcorrs::transfer::{load_image, AffCorrs, AffCorrsConfig, Mask};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> Res<()> {
    tog_nn::alloc::reuse_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let [_, weights, src, tgt, part] = args.as_slice() else {
        return Err("usage: affcorrs_server WEIGHTS.safetensors SRC.png TGT.png PART.png".into());
    };
    let tensors = candle_core::safetensors::load(weights, &Device::Cpu)?;
    let cfg = DinoConfig::vit_small_patch8();
    let dino = Dino::new(
        &cfg,
        VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu),
    )?;
    let ac = AffCorrs::new(dino.clone(), AffCorrsConfig::default())?;
    let src = image::open(src)?.to_rgb8();
    let tgt = image::open(tgt)?.to_rgb8();
    let pm = image::open(part)?.to_luma8();
    let part = Mask::new(
        pm.width() as usize,
        pm.height() as usize,
        pm.pixels().map(|p| p.0[0] > 127).collect(),
    )?;
    // Inputs of the stage rows, computed once.
    let loaded = load_image(&tgt, 256)?;
    let (w, h) = (loaded.width() as usize, loaded.height() as usize);
    let mut chw = vec![0f32; 3 * w * h];
    let (mean, std) = ([0.485f32, 0.456, 0.406], [0.229f32, 0.224, 0.225]);
    for (i, px) in loaded.as_raw().chunks_exact(3).enumerate() {
        for c in 0..3 {
            chw[c * w * h + i] = (f32::from(px[c]) / 255.0 - mean[c]) / std[c];
        }
    }
    let pixels = Tensor::from_vec(chw, (1, 3, h, w), &Device::Cpu)?;
    let tap = [BlockTap::new(11).key().attention(AttentionProbs::ClsRow)];
    let f = dino.forward_taps(&pixels, 4, &tap)?;
    let key = f.blocks[0].key.clone().ok_or("no keys")?;
    let (_, heads, tokens, hd) = key.dims4()?;
    let facet = key
        .narrow(2, 1, tokens - 1)?
        .contiguous()?
        .flatten_all()?
        .to_vec1::<f32>()?;
    let (rows, cols) = f.grid;
    let s_feat = ac.features(&src, false)?;
    let t_feat = ac.features(&tgt, true)?;
    let sal = t_feat.saliency.clone().ok_or("no saliency")?;
    let dim = t_feat.dim;
    let fg: Vec<f32> = (0..rows * cols)
        .filter(|i| sal[*i] > 0.065)
        .flat_map(|i| t_feat.descriptors[i * dim..(i + 1) * dim].to_vec())
        .collect();
    let bg: Vec<f32> = (0..rows * cols)
        .filter(|i| sal[*i] <= 0.065)
        .step_by(8)
        .flat_map(|i| t_feat.descriptors[i * dim..(i + 1) * dim].to_vec())
        .collect();
    let (sr, sc) = s_feat.grid;
    let pgrid = part
        .resize_nearest(
            s_feat.loaded.width() as usize,
            s_feat.loaded.height() as usize,
        )
        .resize_nearest(sc, sr);
    let part_rows: Vec<f32> = (0..sr * sc)
        .filter(|i| pgrid.data[*i])
        .flat_map(|i| s_feat.descriptors[i * dim..(i + 1) * dim].to_vec())
        .collect();
    let unary: Vec<f32> = (0..w * h)
        .map(|i| if (i % w) > w / 2 { 0.1 } else { 0.0 })
        .chain(std::iter::repeat_n(0.0625, w * h))
        .collect();
    eprintln!(
        "grid {rows}x{cols}, fg {} bg(sampled) {} part {} patches",
        fg.len() / dim,
        bg.len() / dim,
        part_rows.len() / dim
    );
    let stdout = std::io::stdout();
    for line in std::io::stdin().lock().lines() {
        let cmd = line?;
        let t = Instant::now();
        match cmd.trim() {
            "" => continue,
            "quit" => break,
            "info" => {
                let mut o = stdout.lock();
                writeln!(
                    o,
                    "{{\"simd\":\"{}\",\"threads\":{}}}",
                    tog_nn::simd::path_name(),
                    rayon::current_num_threads()
                )?;
                o.flush()?;
                continue;
            }
            "mem" => {
                let mut o = stdout.lock();
                writeln!(o, "{{\"peak_rss_mib\":{:.1}}}", tog_testkit::peak_rss_mib())?;
                o.flush()?;
                continue;
            }
            "dino" => {
                std::hint::black_box(dino.forward_taps(&pixels, 4, &tap)?);
            }
            "descriptors" => {
                let d = interleave_heads(&facet, heads, tokens - 1, hd)?;
                std::hint::black_box(log_bin(&d, rows, cols, heads * hd)?);
            }
            "kmeans" => {
                for (x, k) in [(&fg, 80), (&bg, 80), (&part_rows, 10)] {
                    if !x.is_empty() {
                        std::hint::black_box(cosine_kmeans(x, dim, &KMeansConfig::new(k), None)?);
                    }
                }
            }
            "crf" => {
                let crf = DenseCrf2d::affcorrs(w, h, 2, &unary, loaded.as_raw())?;
                std::hint::black_box(crf.inference(10)?);
            }
            "whole" => {
                let s = ac.features(&src, false)?;
                let g = ac.features(&tgt, true)?;
                std::hint::black_box(ac.transfer(&s, std::slice::from_ref(&part), &g, None)?);
            }
            other => return Err(format!("unknown command {other:?}").into()),
        }
        let mut o = stdout.lock();
        writeln!(
            o,
            "{{\"case\":\"{}\",\"s\":{:.6}}}",
            cmd.trim(),
            t.elapsed().as_secs_f64()
        )?;
        o.flush()?;
    }
    Ok(())
}
