//! A faithful port of pycocotools' `COCOeval` for `iouType = 'segm'`
//! (pycocotools 2.0.x `cocoeval.py`: `evaluate` → `computeIoU` /
//! `evaluateImg`, `accumulate`, `summarize`).
//!
//! Kept exactly, quirks included: detections sorted by score with a stable
//! sort and cut to `maxDets[-1] = 100` *before* matching, so the 1- and
//! 10-detection recalls reuse the 100-detection matching; ground truths
//! with `iscrowd` are `ignore` (a crowd may absorb many detections, IoU
//! `|d∧g|/|d|`); a ground truth is "matched" when the stored detection id is
//! `> 0` and a detection when the stored ground-truth id is `!= 0` (so a
//! ground truth with id 0 never counts as matched, as in pycocotools);
//! unmatched detections outside the area range are ignored; precision is
//! made monotone from the right and sampled at 101 recall thresholds with
//! `searchsorted(side='left')`, 0 beyond the last reached recall; a summary
//! over no valid entry is −1. Ground-truth areas come from the annotation's
//! `area` field, detection areas from their masks (`loadRes`).

use tog_kernels::rle::{iou_matrix, Rle};

use crate::Result;

/// One ground-truth instance.
#[derive(Debug, Clone)]
pub struct GtInstance {
    /// Annotation id (see the module docs on id 0).
    pub id: i64,
    /// Category id.
    pub category_id: i64,
    /// Mask.
    pub mask: Rle,
    /// The annotation's `area` field.
    pub area: f64,
    /// Crowd region.
    pub iscrowd: bool,
}

/// One detection (a predicted segment).
#[derive(Debug, Clone)]
pub struct DtInstance {
    /// Category id (ignored when evaluating class-agnostically).
    pub category_id: i64,
    /// Mask.
    pub mask: Rle,
    /// Confidence.
    pub score: f64,
}

/// Ground truths and detections of one image.
#[derive(Debug, Clone, Default)]
pub struct ImageInstances {
    /// Image id.
    pub image_id: i64,
    /// Ground truths in file order.
    pub gts: Vec<GtInstance>,
    /// Detections in results order.
    pub dts: Vec<DtInstance>,
}

/// The 12 numbers of `COCOeval.summarize()`, in its order.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CocoStats {
    /// AP @[.50:.95], all areas, 100 dets.
    pub ap: f64,
    /// AP @.50.
    pub ap50: f64,
    /// AP @.75.
    pub ap75: f64,
    /// AP small (area < 32²).
    pub ap_small: f64,
    /// AP medium.
    pub ap_medium: f64,
    /// AP large (area > 96²).
    pub ap_large: f64,
    /// AR, 1 det.
    pub ar1: f64,
    /// AR, 10 dets.
    pub ar10: f64,
    /// AR, 100 dets.
    pub ar100: f64,
    /// AR small.
    pub ar_small: f64,
    /// AR medium.
    pub ar_medium: f64,
    /// AR large.
    pub ar_large: f64,
}

impl CocoStats {
    /// The stats as pycocotools' `stats` array.
    pub fn to_array(&self) -> [f64; 12] {
        [
            self.ap,
            self.ap50,
            self.ap75,
            self.ap_small,
            self.ap_medium,
            self.ap_large,
            self.ar1,
            self.ar10,
            self.ar100,
            self.ar_small,
            self.ar_medium,
            self.ar_large,
        ]
    }

    fn from_array(s: [f64; 12]) -> Self {
        CocoStats {
            ap: s[0],
            ap50: s[1],
            ap75: s[2],
            ap_small: s[3],
            ap_medium: s[4],
            ap_large: s[5],
            ar1: s[6],
            ar10: s[7],
            ar100: s[8],
            ar_small: s[9],
            ar_medium: s[10],
            ar_large: s[11],
        }
    }
}

/// `np.linspace(start, stop, num)`: `i * step + start`, last exactly `stop`.
fn linspace(start: f64, stop: f64, num: usize) -> Vec<f64> {
    let step = (stop - start) / (num - 1) as f64;
    let mut v: Vec<f64> = (0..num).map(|i| i as f64 * step + start).collect();
    if let Some(last) = v.last_mut() {
        *last = stop;
    }
    v
}

/// `COCOeval.params` for segm.
struct Params {
    iou_thrs: Vec<f64>,
    rec_thrs: Vec<f64>,
    max_dets: [usize; 3],
    area_rng: [[f64; 2]; 4],
}

impl Params {
    fn segm() -> Self {
        Params {
            iou_thrs: linspace(0.5, 0.95, ((0.95f64 - 0.5) / 0.05).round() as usize + 1),
            rec_thrs: linspace(0.0, 1.0, ((1.0f64 - 0.0) / 0.01).round() as usize + 1),
            max_dets: [1, 10, 100],
            area_rng: [
                [0.0, 1e5 * 1e5],
                [0.0, 32.0 * 32.0],
                [32.0 * 32.0, 96.0 * 96.0],
                [96.0 * 96.0, 1e5 * 1e5],
            ],
        }
    }
}

/// `evaluateImg`'s result.
struct EvalImg {
    dt_matches: Vec<Vec<f64>>, // T × D (matched gt id, 0 = none)
    dt_scores: Vec<f64>,
    gt_ignore: Vec<bool>,
    dt_ignore: Vec<Vec<bool>>, // T × D
}

/// One (image, category-or-pool) cell: gts in file order, dts sorted by score and cut to 100.
struct Cell<'a> {
    gts: Vec<&'a GtInstance>,
    dts: Vec<(usize, &'a DtInstance)>, // (1-based result id, dt)
    ious: Vec<f64>,                    // D × G, row-major, gts in file order
}

/// Runs `evaluate()`, `accumulate()` and `summarize()`.
///
/// `images` are the evaluated images (pycocotools `params.imgIds`: every
/// image of the ground truth, sorted here by id); `cat_ids` every category
/// of the ground truth. With `use_cats = false` all instances of an image
/// are pooled (pycocotools `useCats = 0`), ground truths in category-id
/// order then file order.
pub fn evaluate(images: &[ImageInstances], cat_ids: &[i64], use_cats: bool) -> Result<CocoStats> {
    let p = Params::segm();
    let mut order: Vec<usize> = (0..images.len()).collect();
    order.sort_by_key(|&i| images[i].image_id);
    let mut cats: Vec<i64> = cat_ids.to_vec();
    cats.sort_unstable();
    cats.dedup();

    // Result ids as loadRes: 1-based over all detections in input order.
    let mut next_id = 0usize;
    let mut dt_ids: Vec<Vec<usize>> = Vec::with_capacity(images.len());
    for im in images {
        dt_ids.push(
            im.dts
                .iter()
                .map(|_| {
                    next_id += 1;
                    next_id
                })
                .collect(),
        );
    }

    let eval_cats: Vec<Option<i64>> = if use_cats {
        cats.iter().map(|&c| Some(c)).collect()
    } else {
        vec![None]
    };
    let max_det = p.max_dets[2];
    // evalImgs[k][a][i]
    let mut eval_imgs: Vec<Vec<Vec<Option<EvalImg>>>> = Vec::with_capacity(eval_cats.len());
    for cat in &eval_cats {
        let mut cells = Vec::with_capacity(order.len());
        for &ii in &order {
            let im = &images[ii];
            let ids = &dt_ids[ii];
            let (gts, dts): (Vec<&GtInstance>, Vec<(usize, &DtInstance)>) = match cat {
                Some(c) => (
                    im.gts.iter().filter(|g| g.category_id == *c).collect(),
                    im.dts
                        .iter()
                        .enumerate()
                        .filter(|(_, d)| d.category_id == *c)
                        .map(|(j, d)| (ids[j], d))
                        .collect(),
                ),
                None => {
                    let mut g = Vec::new();
                    let mut d = Vec::new();
                    for c in &cats {
                        g.extend(im.gts.iter().filter(|x| x.category_id == *c));
                        d.extend(
                            im.dts
                                .iter()
                                .enumerate()
                                .filter(|(_, x)| x.category_id == *c)
                                .map(|(j, x)| (ids[j], x)),
                        );
                    }
                    (g, d)
                }
            };
            cells.push(compute_iou(gts, dts, max_det)?);
        }
        let mut per_area = Vec::with_capacity(p.area_rng.len());
        for rng in &p.area_rng {
            per_area.push(
                cells
                    .iter()
                    .map(|c| evaluate_img(&p, c, *rng, max_det))
                    .collect(),
            );
        }
        eval_imgs.push(per_area);
    }

    let (precision, recall) = accumulate(&p, &eval_imgs);
    let k_len = eval_cats.len();
    let stats = summarize(&p, &precision, &recall, k_len);
    Ok(CocoStats::from_array(stats))
}

/// `computeIoU`: sort detections by score (stable), keep the first `max_det`, IoU with crowd flags.
fn compute_iou<'a>(
    gts: Vec<&'a GtInstance>,
    mut dts: Vec<(usize, &'a DtInstance)>,
    max_det: usize,
) -> Result<Cell<'a>> {
    dts.sort_by(|a, b| {
        b.1.score
            .partial_cmp(&a.1.score)
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    dts.truncate(max_det);
    let ious = if gts.is_empty() || dts.is_empty() {
        Vec::new()
    } else {
        let d: Vec<Rle> = dts.iter().map(|(_, x)| x.mask.clone()).collect();
        let g: Vec<Rle> = gts.iter().map(|x| x.mask.clone()).collect();
        let crowd: Vec<bool> = gts.iter().map(|x| x.iscrowd).collect();
        iou_matrix(&d, &g, &crowd)?
    };
    Ok(Cell { gts, dts, ious })
}

/// `evaluateImg` for one cell and area range.
fn evaluate_img(p: &Params, cell: &Cell<'_>, a_rng: [f64; 2], max_det: usize) -> Option<EvalImg> {
    if cell.gts.is_empty() && cell.dts.is_empty() {
        return None;
    }
    let g_n = cell.gts.len();
    let ignore: Vec<bool> = cell
        .gts
        .iter()
        .map(|g| g.iscrowd || g.area < a_rng[0] || g.area > a_rng[1])
        .collect();
    // Stable sort: non-ignored first.
    let mut gtind: Vec<usize> = (0..g_n).collect();
    gtind.sort_by_key(|&i| ignore[i]);
    let gt: Vec<&GtInstance> = gtind.iter().map(|&i| cell.gts[i]).collect();
    let gt_ig: Vec<bool> = gtind.iter().map(|&i| ignore[i]).collect();
    let dt: Vec<&(usize, &DtInstance)> = cell.dts.iter().take(max_det).collect();
    let d_n = dt.len();
    let t_n = p.iou_thrs.len();
    let mut gtm = vec![vec![0.0f64; g_n]; t_n];
    let mut dtm = vec![vec![0.0f64; d_n]; t_n];
    let mut dt_ig = vec![vec![false; d_n]; t_n];
    if !cell.ious.is_empty() {
        let iou = |d: usize, g: usize| cell.ious[d * g_n + gtind[g]];
        for (tind, &t) in p.iou_thrs.iter().enumerate() {
            for (dind, (did, _)) in dt.iter().enumerate() {
                let mut best = t.min(1.0 - 1e-10);
                let mut m: Option<usize> = None;
                for gind in 0..g_n {
                    if gtm[tind][gind] > 0.0 && !gt[gind].iscrowd {
                        continue;
                    }
                    if let Some(mm) = m {
                        if !gt_ig[mm] && gt_ig[gind] {
                            break;
                        }
                    }
                    if iou(dind, gind) < best {
                        continue;
                    }
                    best = iou(dind, gind);
                    m = Some(gind);
                }
                if let Some(mm) = m {
                    dt_ig[tind][dind] = gt_ig[mm];
                    dtm[tind][dind] = gt[mm].id as f64;
                    gtm[tind][mm] = *did as f64;
                }
            }
        }
    }
    for (tind, row) in dt_ig.iter_mut().enumerate() {
        for (dind, (_, d)) in dt.iter().enumerate() {
            let area = d.mask.area() as f64;
            let out = area < a_rng[0] || area > a_rng[1];
            row[dind] = row[dind] || (dtm[tind][dind] == 0.0 && out);
        }
    }
    Some(EvalImg {
        dt_matches: dtm,
        dt_scores: dt.iter().map(|(_, d)| d.score).collect(),
        gt_ignore: gt_ig,
        dt_ignore: dt_ig,
    })
}

/// `accumulate`: precision `[T][R][K][A][M]` and recall `[T][K][A][M]`, flattened; −1 = absent.
fn accumulate(p: &Params, eval_imgs: &[Vec<Vec<Option<EvalImg>>>]) -> (Vec<f64>, Vec<f64>) {
    let (t_n, r_n, k_n, a_n, m_n) = (
        p.iou_thrs.len(),
        p.rec_thrs.len(),
        eval_imgs.len(),
        p.area_rng.len(),
        p.max_dets.len(),
    );
    let mut precision = vec![-1.0; t_n * r_n * k_n * a_n * m_n];
    let mut recall = vec![-1.0; t_n * k_n * a_n * m_n];
    let pidx = |t: usize, r: usize, k: usize, a: usize, m: usize| {
        (((t * r_n + r) * k_n + k) * a_n + a) * m_n + m
    };
    let ridx = |t: usize, k: usize, a: usize, m: usize| ((t * k_n + k) * a_n + a) * m_n + m;
    for (k, per_area) in eval_imgs.iter().enumerate() {
        for (a, per_img) in per_area.iter().enumerate() {
            for (m, &max_det) in p.max_dets.iter().enumerate() {
                let e: Vec<&EvalImg> = per_img.iter().flatten().collect();
                if e.is_empty() {
                    continue;
                }
                let mut scores = Vec::new();
                let mut dtm: Vec<Vec<f64>> = vec![Vec::new(); t_n];
                let mut dtig: Vec<Vec<bool>> = vec![Vec::new(); t_n];
                for x in &e {
                    let n = x.dt_scores.len().min(max_det);
                    scores.extend_from_slice(&x.dt_scores[..n]);
                    for t in 0..t_n {
                        dtm[t].extend_from_slice(&x.dt_matches[t][..n]);
                        dtig[t].extend_from_slice(&x.dt_ignore[t][..n]);
                    }
                }
                let mut inds: Vec<usize> = (0..scores.len()).collect();
                inds.sort_by(|&i, &j| {
                    scores[j]
                        .partial_cmp(&scores[i])
                        .unwrap_or(std::cmp::Ordering::Equal)
                });
                let npig = e
                    .iter()
                    .flat_map(|x| x.gt_ignore.iter())
                    .filter(|&&g| !g)
                    .count();
                if npig == 0 {
                    continue;
                }
                for t in 0..t_n {
                    let nd = inds.len();
                    let mut tp = 0.0f64;
                    let mut fp = 0.0f64;
                    let mut rc = Vec::with_capacity(nd);
                    let mut pr = Vec::with_capacity(nd);
                    for &i in &inds {
                        let matched = dtm[t][i] != 0.0;
                        let ig = dtig[t][i];
                        if matched && !ig {
                            tp += 1.0;
                        }
                        if !matched && !ig {
                            fp += 1.0;
                        }
                        rc.push(tp / npig as f64);
                        pr.push(tp / (fp + tp + f64::EPSILON));
                    }
                    recall[ridx(t, k, a, m)] = rc.last().copied().unwrap_or(0.0);
                    for i in (1..nd).rev() {
                        if pr[i] > pr[i - 1] {
                            pr[i - 1] = pr[i];
                        }
                    }
                    for (ri, &thr) in p.rec_thrs.iter().enumerate() {
                        let pi = rc.partition_point(|&x| x < thr);
                        precision[pidx(t, ri, k, a, m)] = if pi < nd { pr[pi] } else { 0.0 };
                    }
                    // pycocotools stops filling at the first index past the end;
                    // later thresholds have larger `pi`, so 0 for all of them as above.
                }
            }
        }
    }
    (precision, recall)
}

/// `summarize`: the 12 standard numbers.
fn summarize(p: &Params, precision: &[f64], recall: &[f64], k_n: usize) -> [f64; 12] {
    let (t_n, r_n, a_n, m_n) = (
        p.iou_thrs.len(),
        p.rec_thrs.len(),
        p.area_rng.len(),
        p.max_dets.len(),
    );
    let mind = |md: usize| p.max_dets.iter().position(|&x| x == md).unwrap_or(m_n - 1);
    let tsel = |thr: Option<f64>| -> Vec<usize> {
        match thr {
            None => (0..t_n).collect(),
            Some(v) => (0..t_n).filter(|&t| p.iou_thrs[t] == v).collect(),
        }
    };
    let mean = |vals: Vec<f64>| -> f64 {
        let v: Vec<f64> = vals.into_iter().filter(|&x| x > -1.0).collect();
        if v.is_empty() {
            -1.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let ap = |thr: Option<f64>, a: usize, md: usize| {
        let m = mind(md);
        let mut vals = Vec::new();
        for t in tsel(thr) {
            for r in 0..r_n {
                for k in 0..k_n {
                    vals.push(precision[(((t * r_n + r) * k_n + k) * a_n + a) * m_n + m]);
                }
            }
        }
        mean(vals)
    };
    let ar = |a: usize, md: usize| {
        let m = mind(md);
        let mut vals = Vec::new();
        for t in 0..t_n {
            for k in 0..k_n {
                vals.push(recall[((t * k_n + k) * a_n + a) * m_n + m]);
            }
        }
        mean(vals)
    };
    [
        ap(None, 0, 100),
        ap(Some(0.5), 0, 100),
        ap(Some(0.75), 0, 100),
        ap(None, 1, 100),
        ap(None, 2, 100),
        ap(None, 3, 100),
        ar(0, 1),
        ar(0, 10),
        ar(0, 100),
        ar(1, 100),
        ar(2, 100),
        ar(3, 100),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use tog_kernels::BitMask;

    fn rect(x0: usize, y0: usize, x1: usize, y1: usize) -> Rle {
        let m = BitMask::from_fn(40, 30, |x, y| {
            (x0..x1).contains(&x) && (y0..y1).contains(&y)
        });
        Rle::encode(&m).unwrap()
    }

    fn gt(id: i64, mask: Rle) -> GtInstance {
        let area = mask.area() as f64;
        GtInstance {
            id,
            category_id: 1,
            mask,
            area,
            iscrowd: false,
        }
    }

    fn dt(mask: Rle, score: f64) -> DtInstance {
        DtInstance {
            category_id: 1,
            mask,
            score,
        }
    }

    #[test]
    fn a_false_positive_ranked_first_halves_precision() {
        // One GT; a disjoint detection scores higher than a perfect one:
        // precision is 1/2 at every recall threshold, at every IoU threshold.
        let im = ImageInstances {
            image_id: 1,
            gts: vec![gt(1, rect(2, 2, 12, 12))],
            dts: vec![dt(rect(20, 20, 30, 28), 0.9), dt(rect(2, 2, 12, 12), 0.8)],
        };
        let s = evaluate(&[im], &[1], true).unwrap();
        assert!(
            (s.ap - 0.5).abs() < 1e-12 && (s.ap50 - 0.5).abs() < 1e-12,
            "{s:?}"
        );
        // Both areas are below 32^2: small only; medium and large have no GT.
        assert!((s.ap_small - 0.5).abs() < 1e-12);
        assert_eq!((s.ap_medium, s.ap_large), (-1.0, -1.0));
        // With one detection allowed, the FP is the only one: recall 0.
        assert_eq!(s.ar1, 0.0);
        assert_eq!(s.ar100, 1.0);
    }

    #[test]
    fn a_ground_truth_with_id_zero_never_counts_as_matched() {
        // pycocotools stores the matched GT id and tests it against 0.
        let mk = |id| ImageInstances {
            image_id: 1,
            gts: vec![gt(id, rect(2, 2, 12, 12))],
            dts: vec![dt(rect(2, 2, 12, 12), 0.8)],
        };
        // tp / (tp + fp + eps): a perfect detection scores 1 - 2.2e-16, as in pycocotools.
        assert!((evaluate(&[mk(1)], &[1], true).unwrap().ap - 1.0).abs() < 1e-15);
        assert_eq!(evaluate(&[mk(0)], &[1], true).unwrap().ap, 0.0);
    }

    #[test]
    fn no_ground_truth_gives_minus_one() {
        let im = ImageInstances {
            image_id: 1,
            gts: vec![],
            dts: vec![dt(rect(2, 2, 12, 12), 0.8)],
        };
        let s = evaluate(&[im], &[1], false).unwrap();
        assert_eq!(s.to_array(), [-1.0; 12]);
    }

    #[test]
    fn linspace_matches_numpy() {
        let r = linspace(0.0, 1.0, 101);
        assert_eq!(r.len(), 101);
        assert_eq!(r[100], 1.0);
        assert_eq!(r[7], 7.0 * 0.01);
        let t = linspace(0.5, 0.95, 10);
        assert!(t.contains(&0.5) && t.contains(&0.75), "{t:?}");
    }
}
