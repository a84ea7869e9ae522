//! Named intermediate outputs ("taps") of a network, and their comparison
//! with a reference implementation's.
//!
//! Each model crate can run its network and return every stage the reference
//! exposes as a [`Tap`]: a row-major `f32` tensor in the *reference's* layout
//! (NCHW for PyTorch convolution maps, `[tokens, dim]` for transformers …),
//! with the [`Tier`] the project documents for that stage. [`compare`] checks
//! one tap against the reference's values and says by how much it differs;
//! `tog parity` prints the table and names the first stage that diverges.
//!
//! Taps are listed in the order the network computes them, so the first
//! failing tap is the first diverging stage.

use crate::conv::FeatureMap;

/// How a tap is compared with its reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tier {
    /// Element-wise: `|ours − ref| ≤ abs·s + rel·|ref|` for every value,
    /// where `s` is 1, or with `scaled` the tap's largest |ref| when that is
    /// above 1 (f32 rounding grows with the magnitude a network computes at).
    Close {
        /// The tier's name in `docs/conventions.md` (`EXACT`, `LAYER`, `ENCODER`, …).
        name: &'static str,
        /// Absolute bound.
        abs: f32,
        /// Relative bound.
        rel: f32,
        /// Whether the absolute bound scales with the tap's largest |ref|.
        scaled: bool,
    },
    /// Binary masks (values 0 or 1): the intersection over union of the
    /// whole tensor, and of each entry along the first axis, is at least
    /// `min_iou` (a logit within tolerance of the threshold may flip).
    MaskIou {
        /// Smallest IoU accepted.
        min_iou: f32,
    },
}

impl Tier {
    /// Integers, labels, orders: equal.
    pub const EXACT: Tier = Tier::close("EXACT", 0.0, 0.0);
    /// A single layer or operation: 1e-5 absolute.
    pub const LAYER: Tier = Tier::close("LAYER", 1e-5, 0.0);
    /// A whole f32 encoder or network: 1e-4 absolute + 1e-3 relative, the
    /// absolute part scaled by the tap's largest |ref| when that is above 1.
    ///
    /// The parity tests' `ENCODER` (tog-testkit) is unscaled: tiny random
    /// networks compute at magnitudes near 1. Full-size networks reach
    /// 10–1000 (a ResNet-50's `layer4`, S²A-Net's backbone), where f32
    /// rounding alone breaks an unscaled 1e-4: PyTorch's own f32 forward of a
    /// calibrated random ResNet-50 differs from its f64 forward by up to 5e-4
    /// at 229 `layer4` values. Scaled, the bound is 1e-4 of the tap's range.
    pub const ENCODER: Tier = Tier::scaled("ENCODER", 1e-4, 1e-3);
    /// A mask thresholded after a network: IoU ≥ 0.99.
    pub const MASK: Tier = Tier::MaskIou { min_iou: 0.99 };

    /// A named element-wise tier with its own bounds (say why in the
    /// producing code).
    pub const fn close(name: &'static str, abs: f32, rel: f32) -> Tier {
        Tier::Close {
            name,
            abs,
            rel,
            scaled: false,
        }
    }

    /// As [`Tier::close`], the absolute bound scaled by the tap's largest
    /// |ref| when that is above 1.
    pub const fn scaled(name: &'static str, abs: f32, rel: f32) -> Tier {
        Tier::Close {
            name,
            abs,
            rel,
            scaled: true,
        }
    }

    /// A short description for tables: `ENCODER (1e-4·range + 1e-3·|ref|)`,
    /// where `range` is max(1, the tap's largest |ref|) in a scaled tier.
    pub fn describe(&self) -> String {
        match *self {
            Tier::Close {
                name,
                abs: 0.0,
                rel: 0.0,
                ..
            } => name.to_string(),
            Tier::Close {
                name,
                abs,
                rel,
                scaled,
            } => {
                let a = if scaled {
                    format!("{abs:e}·range")
                } else {
                    format!("{abs:e}")
                };
                if rel == 0.0 {
                    format!("{name} ({a})")
                } else {
                    format!("{name} ({a} + {rel:e}·|ref|)")
                }
            }
            Tier::MaskIou { min_iou } => format!("MASK (IoU ≥ {min_iou})"),
        }
    }
}

/// One named intermediate output.
#[derive(Clone, Debug, PartialEq)]
pub struct Tap {
    /// Stage name, e.g. `stem.maxpool` or `layer3`; the reference file uses
    /// the same name.
    pub name: String,
    /// Shape in the reference's layout.
    pub shape: Vec<usize>,
    /// Row-major values (`shape.iter().product()` of them).
    pub data: Vec<f32>,
    /// How it is compared.
    pub tier: Tier,
}

/// A network's taps in the order it computes them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Taps {
    taps: Vec<Tap>,
}

impl Taps {
    /// No taps.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a tap. `data.len()` must equal the product of `shape`.
    pub fn push(&mut self, name: impl Into<String>, shape: Vec<usize>, data: Vec<f32>, tier: Tier) {
        let name = name.into();
        debug_assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "tap {name}: shape and data disagree"
        );
        self.taps.push(Tap {
            name,
            shape,
            data,
            tier,
        });
    }

    /// Appends a channels-last feature map as an NCHW tap (PyTorch's layout).
    pub fn push_nchw(&mut self, name: impl Into<String>, map: &FeatureMap, tier: Tier) {
        let (b, h, w, c) = (map.batch, map.height, map.width, map.channels);
        let mut data = vec![0f32; b * h * w * c];
        for n in 0..b {
            for y in 0..h {
                for x in 0..w {
                    let src = &map.data[((n * h + y) * w + x) * c..][..c];
                    for (ch, &v) in src.iter().enumerate() {
                        data[((n * c + ch) * h + y) * w + x] = v;
                    }
                }
            }
        }
        self.push(name, vec![b, c, h, w], data, tier);
    }

    /// Appends every tap of `other`, each name prefixed with `prefix` (e.g.
    /// `image0.`); an empty prefix keeps the names.
    pub fn extend_prefixed(&mut self, prefix: &str, other: Taps) {
        for mut t in other.taps {
            t.name = format!("{prefix}{}", t.name);
            self.taps.push(t);
        }
    }

    /// The taps in order.
    pub fn iter(&self) -> std::slice::Iter<'_, Tap> {
        self.taps.iter()
    }

    /// The tap called `name`.
    pub fn get(&self, name: &str) -> Option<&Tap> {
        self.taps.iter().find(|t| t.name == name)
    }

    /// How many taps.
    pub fn len(&self) -> usize {
        self.taps.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.taps.is_empty()
    }

    /// The taps, by value.
    pub fn into_vec(self) -> Vec<Tap> {
        self.taps
    }
}

impl IntoIterator for Taps {
    type Item = Tap;
    type IntoIter = std::vec::IntoIter<Tap>;
    fn into_iter(self) -> Self::IntoIter {
        self.taps.into_iter()
    }
}

/// The order of our rows of a set (proposals, detections, generated masks)
/// that puts each beside its partner in the reference's order, so that the
/// set's taps compare element-wise: for each reference row `j` in turn, the
/// unpaired row `i` of ours with the largest `key(i, j)` (compared
/// lexicographically; `None`: not a partner, e.g. another label), ties to
/// the row nearest `j`. A reference row without a partner takes the next
/// unpaired row of ours (whose values then differ, so the comparison fails
/// there); rows of ours left over follow in order. The result is a
/// permutation of `0..ours`.
pub fn reference_order(
    ours: usize,
    theirs: usize,
    mut key: impl FnMut(usize, usize) -> Option<(f64, f64)>,
) -> Vec<usize> {
    let better = |a: (f64, f64), b: (f64, f64)| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1));
    let mut used = vec![false; ours];
    let mut slots: Vec<Option<usize>> = Vec::with_capacity(theirs);
    for j in 0..theirs {
        let mut best: Option<(usize, (f64, f64))> = None;
        for i in (0..ours).filter(|&i| !used[i]) {
            let Some(k) = key(i, j) else { continue };
            let wins = match best {
                None => true,
                Some((b, bk)) => match better(k, bk) {
                    std::cmp::Ordering::Greater => true,
                    std::cmp::Ordering::Less => false,
                    std::cmp::Ordering::Equal => i.abs_diff(j) < b.abs_diff(j),
                },
            };
            if wins {
                best = Some((i, k));
            }
        }
        if let Some((i, _)) = best {
            used[i] = true;
        }
        slots.push(best.map(|b| b.0));
    }
    let mut rest: Vec<usize> = (0..ours).filter(|&i| !used[i]).collect();
    rest.reverse();
    let mut order: Vec<usize> = slots
        .into_iter()
        .filter_map(|s| s.or_else(|| rest.pop()))
        .collect();
    rest.reverse();
    order.extend(rest);
    order
}

/// What comparing one tap found.
#[derive(Clone, Debug, PartialEq)]
pub struct TapComparison {
    /// Tap name.
    pub name: String,
    /// Our shape.
    pub shape: Vec<usize>,
    /// The reference's shape.
    pub reference_shape: Vec<usize>,
    /// Largest |ours − ref| (NaN when the shapes differ).
    pub max_abs: f64,
    /// Mean |ours − ref| (NaN when the shapes differ).
    pub mean_abs: f64,
    /// `max_abs / max |ref|` (0 when the reference is all zeros and we match).
    pub rel: f64,
    /// Smallest IoU (whole tensor or per entry) for [`Tier::MaskIou`] taps.
    pub min_iou: Option<f64>,
    /// Values outside the tier (element-wise tiers).
    pub failures: usize,
    /// Flat index of the worst value, with ours and the reference's there.
    pub worst: Option<(usize, f32, f32)>,
    /// The tier applied.
    pub tier: Tier,
    /// Whether the tap is within its tier.
    pub pass: bool,
    /// Why it failed, in words (empty when it passed).
    pub reason: String,
}

fn iou(a: &[f32], b: &[f32]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (x > 0.5, y > 0.5);
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Compares `ours` with the reference's values of the same tap.
pub fn compare(ours: &Tap, reference_shape: &[usize], reference: &[f32]) -> TapComparison {
    compare_with_floor(ours, reference_shape, reference, 0.0)
}

/// [`compare`] with the reference's own f32 rounding error for this tap
/// (`floor`: max |its f32 − its f64 values|): an element-wise bound widens
/// by `2·floor`, since two f32 computations each as close to the exact
/// values as the reference's may differ by twice its error. Mask tiers are
/// unchanged.
pub fn compare_with_floor(
    ours: &Tap,
    reference_shape: &[usize],
    reference: &[f32],
    floor: f64,
) -> TapComparison {
    let mut out = TapComparison {
        name: ours.name.clone(),
        shape: ours.shape.clone(),
        reference_shape: reference_shape.to_vec(),
        max_abs: f64::NAN,
        mean_abs: f64::NAN,
        rel: f64::NAN,
        min_iou: None,
        failures: 0,
        worst: None,
        tier: ours.tier,
        pass: false,
        reason: String::new(),
    };
    if ours.shape != reference_shape || ours.data.len() != reference.len() {
        out.reason = format!(
            "shape {:?}, the reference's is {:?}",
            ours.shape, reference_shape
        );
        return out;
    }
    let (mut max_abs, mut sum_abs, mut max_ref) = (0f64, 0f64, 0f64);
    let mut failures = 0usize;
    let mut worst: Option<(usize, f32, f32)> = None;
    let mut worst_excess = f64::NEG_INFINITY;
    let (abs_bound, rel_bound) = match ours.tier {
        Tier::Close {
            abs, rel, scaled, ..
        } => {
            let scale = if scaled {
                reference
                    .iter()
                    .filter(|r| r.is_finite())
                    .fold(1f64, |m, &r| m.max((r as f64).abs()))
            } else {
                1.0
            };
            (abs as f64 * scale + 2.0 * floor.max(0.0), rel as f64)
        }
        Tier::MaskIou { .. } => (f64::INFINITY, 0.0),
    };
    for (i, (&o, &r)) in ours.data.iter().zip(reference).enumerate() {
        let d = (o as f64 - r as f64).abs();
        let d = if o.is_nan() != r.is_nan() || (o.is_infinite() && o != r) {
            f64::INFINITY
        } else if o.is_nan() || o == r {
            0.0
        } else {
            d
        };
        max_abs = max_abs.max(d);
        sum_abs += d;
        if r.is_finite() {
            max_ref = max_ref.max((r as f64).abs());
        }
        let bound = abs_bound + rel_bound * (r as f64).abs();
        if d > bound {
            failures += 1;
        }
        let excess = d - bound;
        if excess > worst_excess {
            worst_excess = excess;
            worst = Some((i, o, r));
        }
    }
    out.max_abs = max_abs;
    out.mean_abs = if reference.is_empty() {
        0.0
    } else {
        sum_abs / reference.len() as f64
    };
    out.rel = if max_ref > 0.0 {
        max_abs / max_ref
    } else if max_abs == 0.0 {
        0.0
    } else {
        f64::INFINITY
    };
    out.worst = worst;
    match ours.tier {
        Tier::Close { .. } => {
            out.failures = failures;
            out.pass = failures == 0;
            if !out.pass {
                let (i, o, r) = worst.unwrap_or((0, 0.0, 0.0));
                out.reason = format!(
                    "{failures} of {} values outside {}; worst at index {i}: ours {o}, reference {r}",
                    reference.len(),
                    ours.tier.describe()
                );
            }
        }
        Tier::MaskIou { min_iou } => {
            let mut lowest = iou(&ours.data, reference);
            let rows = ours.shape.first().copied().unwrap_or(1).max(1);
            if ours.shape.len() > 1 && !reference.is_empty() {
                let per = reference.len() / rows;
                for k in 0..rows {
                    let (a, b) = (&ours.data[k * per..][..per], &reference[k * per..][..per]);
                    lowest = lowest.min(iou(a, b));
                }
            }
            out.min_iou = Some(lowest);
            out.pass = lowest as f32 >= min_iou;
            if !out.pass {
                out.reason = format!("IoU {lowest:.4} < {min_iou}");
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tap(data: Vec<f32>, tier: Tier) -> Tap {
        Tap {
            name: "t".into(),
            shape: vec![data.len()],
            data,
            tier,
        }
    }

    #[test]
    fn close_tiers_count_values_outside() {
        let r = [1.0f32, 2.0, 100.0];
        let ok = compare(&tap(vec![1.00005, 2.0, 100.09], Tier::ENCODER), &[3], &r);
        assert!(ok.pass, "{ok:?}");
        let bad = compare(&tap(vec![1.0, 2.02, 100.0], Tier::ENCODER), &[3], &r);
        assert!(!bad.pass);
        assert_eq!(bad.failures, 1);
        assert_eq!(bad.worst.map(|w| w.0), Some(1));
        assert!((bad.max_abs - 0.02).abs() < 1e-6);
        let exact = compare(&tap(vec![1.0, 2.0, 100.00001], Tier::EXACT), &[3], &r);
        assert!(!exact.pass);
        // scaled: the absolute 1e-4 becomes 1e-2 next to a value of 100 …
        let near_zero = [0.0f32, 100.0];
        let c = compare(&tap(vec![0.009, 100.0], Tier::ENCODER), &[2], &near_zero);
        assert!(c.pass, "{c:?}");
        let c = compare(&tap(vec![0.011, 100.0], Tier::ENCODER), &[2], &near_zero);
        assert!(!c.pass, "{c:?}");
        // … but not in an unscaled tier, nor below a range of 1
        let unscaled = Tier::close("U", 1e-4, 1e-3);
        assert!(!compare(&tap(vec![0.009, 100.0], unscaled), &[2], &near_zero).pass);
        let small = [0.0f32, 0.5];
        assert!(!compare(&tap(vec![2e-4, 0.5], Tier::ENCODER), &[2], &small).pass);
    }

    #[test]
    fn a_floor_widens_element_bounds_by_twice_itself() {
        let r = [0.0f32, 0.5];
        let t = tap(vec![2.9e-4, 0.5], Tier::ENCODER);
        assert!(!compare(&t, &[2], &r).pass);
        assert!(!compare_with_floor(&t, &[2], &r, 5e-5).pass);
        assert!(compare_with_floor(&t, &[2], &r, 1e-4).pass);
        // masks are compared by IoU whatever the floor
        let mut m = tap(vec![1.0, 0.0], Tier::MASK);
        m.shape = vec![2];
        assert!(!compare_with_floor(&m, &[2], &[0.0, 1.0], 10.0).pass);
    }

    #[test]
    fn shape_and_nan_differences_fail() {
        let r = [1.0f32, 2.0];
        let c = compare(&tap(vec![1.0, 2.0], Tier::LAYER), &[1, 2], &r);
        assert!(!c.pass && c.reason.contains("shape"));
        let n = compare(&tap(vec![1.0, f32::NAN], Tier::LAYER), &[2], &r);
        assert!(!n.pass && n.max_abs.is_infinite());
    }

    #[test]
    fn masks_by_iou_per_entry() {
        let mut a = vec![0f32; 200];
        let mut b = vec![0f32; 200];
        for i in 0..100 {
            a[i] = 1.0;
            b[i] = 1.0;
        }
        a[100] = 1.0; // entry 1 gains one pixel it lacked entirely
        let mut t = tap(a, Tier::MASK);
        t.shape = vec![2, 100];
        let c = compare(&t, &[2, 100], &b);
        assert!(
            !c.pass,
            "an entry empty in the reference but not ours: {c:?}"
        );
        t.data[100] = 0.0;
        t.data[0] = 0.0; // one pixel of 100 lost: IoU 0.99
        let c = compare(&t, &[2, 100], &b);
        assert!(c.pass, "{c:?}");
        assert_eq!(c.min_iou, Some(0.99));
    }

    #[test]
    fn reference_order_pairs_best_first_and_keeps_every_row() {
        // ours 0 and 1 both fit reference row 0 equally: the nearer index wins
        let key = |i: usize, j: usize| {
            let ours = [5.0f64, 5.0, 9.0];
            let theirs = [5.0, 9.0, 5.0];
            Some((-(ours[i] - theirs[j]).abs(), 0.0))
        };
        assert_eq!(reference_order(3, 3, key), vec![0, 2, 1]);
        // a reference row without a partner takes the next row left; extras follow
        let none_for_1 = |i: usize, j: usize| (j != 1).then_some((-(i.abs_diff(j) as f64), 0.0));
        assert_eq!(reference_order(4, 2, none_for_1), vec![0, 1, 2, 3]);
        assert_eq!(reference_order(2, 3, |_, _| None), vec![0, 1]);
        // the second key decides between equal first keys
        let second = |i: usize, _j: usize| Some((1.0, i as f64));
        assert_eq!(reference_order(3, 1, second), vec![2, 0, 1]);
    }

    #[test]
    fn nchw_from_channels_last() {
        let mut m = FeatureMap::zeros(1, 2, 2, 3);
        for (i, v) in m.data.iter_mut().enumerate() {
            *v = i as f32;
        }
        let mut taps = Taps::new();
        taps.push_nchw("m", &m, Tier::EXACT);
        let t = taps.get("m").expect("pushed");
        assert_eq!(t.shape, vec![1, 3, 2, 2]);
        // channel 1 of pixels (0,0), (0,1), (1,0), (1,1)
        assert_eq!(&t.data[4..8], &[1.0, 4.0, 7.0, 10.0]);
    }
}
