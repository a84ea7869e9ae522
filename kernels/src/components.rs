//! Connected components of a [`BitMask`] and SAM's small-region removal.
//!
//! Labelling works on horizontal runs of set pixels joined with a
//! union-find. Components are numbered `1..=n` in the order OpenCV's
//! `connectedComponentsWithStats` gives them, so "the first largest
//! component" means the same thing here and upstream:
//! - 8-connectivity (OpenCV's block-based Spaghetti/BBDT scan over 2×2
//!   blocks): by the first 2×2 block, in block-raster order
//!   (`(y / 2, x / 2)`), that holds a pixel of the component;
//! - 4-connectivity (pixel-based scan): by the first pixel in raster order.

use crate::bitmask::{BitMask, PixelBox};

/// Pixel adjacency used to join pixels into components.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Connectivity {
    /// Edge neighbours only.
    Four,
    /// Edge and corner neighbours.
    Eight,
}

/// What [`remove_small_regions`] removes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RegionMode {
    /// Fill unset regions (holes) smaller than the threshold.
    Holes,
    /// Remove set regions (islands) smaller than the threshold.
    Islands,
}

/// One horizontal run of set pixels `x0 <= x < x1` in row `y`.
#[derive(Debug, Clone, Copy)]
struct Run {
    y: u32,
    x0: u32,
    x1: u32,
}

/// The connected components of a mask.
#[derive(Debug, Clone)]
pub struct Components {
    width: usize,
    height: usize,
    runs: Vec<Run>,
    /// Label (1-based) of each run.
    run_label: Vec<u32>,
    areas: Vec<u64>,
    bboxes: Vec<PixelBox>,
    background: u64,
}

impl Components {
    /// Number of components (OpenCV's `n_labels - 1`).
    pub fn len(&self) -> usize {
        self.areas.len()
    }
    /// Whether the mask had no set pixel.
    pub fn is_empty(&self) -> bool {
        self.areas.is_empty()
    }
    /// Pixel count of component `label` (1-based) at index `label - 1`.
    pub fn areas(&self) -> &[u64] {
        &self.areas
    }
    /// Bounding box of component `label` at index `label - 1`.
    pub fn bboxes(&self) -> &[PixelBox] {
        &self.bboxes
    }
    /// Unset pixel count (OpenCV's area of label 0).
    pub fn background_area(&self) -> u64 {
        self.background
    }
    /// Row-major label image: 0 for unset pixels, `1..=len()` otherwise.
    pub fn label_image(&self) -> Vec<u32> {
        let mut out = vec![0u32; self.width * self.height];
        for (r, &l) in self.runs.iter().zip(&self.run_label) {
            let base = r.y as usize * self.width;
            out[base + r.x0 as usize..base + r.x1 as usize].fill(l);
        }
        out
    }
    /// The union of the components whose labels satisfy `keep(label)`.
    pub fn mask_where(&self, keep: impl Fn(u32) -> bool) -> BitMask {
        let wpr = BitMask::words_for_width(self.width);
        let mut words = vec![0u64; wpr * self.height];
        for (r, &l) in self.runs.iter().zip(&self.run_label) {
            if keep(l) {
                set_run(
                    &mut words[r.y as usize * wpr..(r.y as usize + 1) * wpr],
                    r.x0,
                    r.x1,
                );
            }
        }
        BitMask::from_words(self.width, self.height, words)
            .unwrap_or_else(|_| BitMask::new(self.width, self.height))
    }
}

/// Sets bits `x0..x1` of a packed row.
fn set_run(row: &mut [u64], x0: u32, x1: u32) {
    let (x0, x1) = (x0 as usize, x1 as usize);
    let mut x = x0;
    while x < x1 {
        let (wi, sh) = (x / 64, x % 64);
        let n = (64 - sh).min(x1 - x);
        let bits = if n == 64 {
            u64::MAX
        } else {
            ((1u64 << n) - 1) << sh
        };
        if let Some(w) = row.get_mut(wi) {
            *w |= bits;
        }
        x += n;
    }
}

/// Appends the runs of one packed row.
fn row_runs(row: &[u64], width: usize, y: u32, out: &mut Vec<Run>) {
    let mut x = 0usize;
    while x < width {
        let Some(s) = next_bit(row, x, width, false) else {
            return;
        };
        let e = next_bit(row, s, width, true).unwrap_or(width);
        out.push(Run {
            y,
            x0: s as u32,
            x1: e as u32,
        });
        x = e;
    }
}

/// First index `>= from` (and `< width`) whose bit is set (or unset when
/// `invert`).
fn next_bit(row: &[u64], from: usize, width: usize, invert: bool) -> Option<usize> {
    let mut wi = from / 64;
    let mut w = row.get(wi)?;
    let mut cur = if invert { !w } else { *w } & (u64::MAX << (from % 64));
    loop {
        if cur != 0 {
            let x = wi * 64 + cur.trailing_zeros() as usize;
            return (x < width).then_some(x);
        }
        wi += 1;
        w = row.get(wi)?;
        cur = if invert { !w } else { *w };
    }
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let p = parent[i as usize];
        parent[i as usize] = parent[p as usize];
        i = p;
    }
    i
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi as usize] = lo;
    }
}

/// Labels the connected components of the set pixels of `mask`.
pub fn connected_components(mask: &BitMask, conn: Connectivity) -> Components {
    let (width, height) = mask.dims();
    let mut runs = Vec::new();
    let mut row_start = Vec::with_capacity(height + 1);
    for y in 0..height {
        row_start.push(runs.len());
        row_runs(mask.row(y), width, y as u32, &mut runs);
    }
    row_start.push(runs.len());
    let mut parent: Vec<u32> = (0..runs.len() as u32).collect();
    // Runs touch when their x ranges overlap (4) or overlap after growing by
    // one pixel each side (8).
    let slack = u32::from(conn == Connectivity::Eight);
    for y in 1..height {
        let (p0, p1) = (row_start[y - 1], row_start[y]);
        let c1 = row_start[y + 1];
        let mut j = p0;
        for i in p1..c1 {
            let cur = runs[i];
            while j < p1 && runs[j].x1 + slack <= cur.x0 {
                j += 1;
            }
            let mut k = j;
            while k < p1 && runs[k].x0 < cur.x1 + slack {
                union(&mut parent, i as u32, k as u32);
                k += 1;
            }
        }
    }
    // One entry per root: OpenCV order key and accumulated stats.
    let key = |r: &Run| match conn {
        Connectivity::Eight => ((r.y / 2) as u64) << 32 | (r.x0 / 2) as u64,
        Connectivity::Four => (r.y as u64) << 32 | r.x0 as u64,
    };
    let mut root_slot = vec![u32::MAX; runs.len()];
    let mut stats: Vec<(u64, u64, PixelBox)> = Vec::new();
    let mut run_slot = Vec::with_capacity(runs.len());
    for (i, &r) in runs.iter().enumerate() {
        let root = find(&mut parent, i as u32) as usize;
        if root_slot[root] == u32::MAX {
            root_slot[root] = stats.len() as u32;
            stats.push((
                u64::MAX,
                0,
                PixelBox {
                    x0: r.x0,
                    y0: r.y,
                    x1: r.x1,
                    y1: r.y + 1,
                },
            ));
        }
        let s = &mut stats[root_slot[root] as usize];
        s.0 = s.0.min(key(&r));
        s.1 += (r.x1 - r.x0) as u64;
        s.2 = PixelBox {
            x0: s.2.x0.min(r.x0),
            y0: s.2.y0.min(r.y),
            x1: s.2.x1.max(r.x1),
            y1: s.2.y1.max(r.y + 1),
        };
        run_slot.push(root_slot[root]);
    }
    let mut order: Vec<usize> = (0..stats.len()).collect();
    order.sort_by_key(|&s| stats[s].0);
    let mut label_of_slot = vec![0u32; stats.len()];
    for (rank, &s) in order.iter().enumerate() {
        label_of_slot[s] = rank as u32 + 1;
    }
    let areas: Vec<u64> = order.iter().map(|&s| stats[s].1).collect();
    let total: u64 = areas.iter().sum();
    Components {
        width,
        height,
        run_label: run_slot
            .iter()
            .map(|&s| label_of_slot[s as usize])
            .collect(),
        runs,
        bboxes: order.iter().map(|&s| stats[s].2).collect(),
        areas,
        background: (width * height) as u64 - total,
    }
}

/// segment-anything's `utils/amg.py::remove_small_regions`: removes
/// islands, or fills holes, whose 8-connected area is `< area_thresh`.
/// Returns the new mask and whether anything was selected for change
/// (upstream's `modified` flag: `false` means the input came back as is).
///
/// Holes are the 8-connected components of the unset pixels (the image
/// border is not special: unset regions touching it count as holes too).
/// In island mode, when every island is small, upstream keeps the first
/// largest one (in OpenCV's label order, see the module docs).
pub fn remove_small_regions(mask: &BitMask, area_thresh: f64, mode: RegionMode) -> (BitMask, bool) {
    let holes = mode == RegionMode::Holes;
    let working = if holes { mask.not() } else { mask.clone() };
    let comps = connected_components(&working, Connectivity::Eight);
    let small: Vec<bool> = comps
        .areas
        .iter()
        .map(|&s| (s as f64) < area_thresh)
        .collect();
    if !small.iter().any(|&s| s) {
        return (mask.clone(), false);
    }
    let is_small = |l: u32| small[l as usize - 1];
    if holes {
        // Keep label 0 (the set pixels) and the small holes.
        let filled = comps.mask_where(is_small);
        return (mask.or(&filled).unwrap_or_else(|_| mask.clone()), true);
    }
    if small.iter().all(|&s| s) {
        // Upstream: `np.argmax(sizes)`, the first maximum.
        let mut best = 0usize;
        for (i, &a) in comps.areas.iter().enumerate() {
            if a > comps.areas[best] {
                best = i;
            }
        }
        let keep = best as u32 + 1;
        return (comps.mask_where(|l| l == keep), true);
    }
    (comps.mask_where(|l| !is_small(l)), true)
}
