//! Bit-level helpers of the RLE codec: 64×64 block transposition between
//! row-major and column-major bit-packed layouts, run scanning and run
//! filling on column-major streams.

/// Transposes a 64×64 bit block in place: on entry bit `c` of `a[r]` is
/// element `(r, c)`; on exit bit `r` of `a[c]` is that element.
#[inline]
pub(crate) fn transpose64(a: &mut [u64; 64]) {
    let mut j: usize = 32;
    let mut m: u64 = 0x0000_0000_FFFF_FFFF;
    while j != 0 {
        let mut k = 0usize;
        while k < 64 {
            let t = ((a[k] >> j) ^ a[k + j]) & m;
            a[k] ^= t << j;
            a[k + j] ^= t;
            k = (k + j + 1) & !j;
        }
        j >>= 1;
        m ^= m << j;
    }
}

/// Where a block transposition reads and writes: source rows
/// `src_row0..src_row0 + nrows` and source columns `64 * src_word0 ..
/// 64 * src_word0 + ncols` (row stride `src_wpr` words) go to destination
/// row `dst_row0 + (column offset)`, bit `(row offset) % 64` of word
/// `dst_word0 + (row offset) / 64` (row stride `dst_wpr` words).
pub(crate) struct Span {
    pub src_wpr: usize,
    pub src_row0: usize,
    pub nrows: usize,
    pub src_word0: usize,
    pub ncols: usize,
    pub dst_wpr: usize,
    pub dst_row0: usize,
    pub dst_word0: usize,
}

/// Transposes the window described by `s` from `src` into `dst`, 64×64
/// blocks at a time (all-zero blocks skipped; `dst` must start zeroed).
pub(crate) fn transpose_span(src: &[u64], dst: &mut [u64], s: &Span) {
    let mut block = [0u64; 64];
    for rb in 0..s.nrows.div_ceil(64) {
        let nr = (s.nrows - rb * 64).min(64);
        for cb in 0..s.ncols.div_ceil(64) {
            let nc = (s.ncols - cb * 64).min(64);
            let mut any = 0u64;
            for (r, slot) in block.iter_mut().enumerate() {
                *slot = if r < nr {
                    src[(s.src_row0 + rb * 64 + r) * s.src_wpr + s.src_word0 + cb]
                } else {
                    0
                };
                any |= *slot;
            }
            if any == 0 {
                continue;
            }
            transpose64(&mut block);
            for (c, &word) in block.iter().enumerate().take(nc) {
                dst[(s.dst_row0 + cb * 64 + c) * s.dst_wpr + s.dst_word0 + rb] = word;
            }
        }
    }
}

/// Builds pycocotools-style run lengths (first run zeros, last run always
/// emitted) of a column-major pixel stream.
pub(crate) struct RunBuilder {
    counts: Vec<u32>,
    run: u32,
    cur: u64,
}

impl RunBuilder {
    pub(crate) fn new() -> Self {
        RunBuilder {
            counts: Vec::new(),
            run: 0,
            cur: 0,
        }
    }

    /// `n` zero pixels.
    #[inline]
    pub(crate) fn zeros(&mut self, n: usize) {
        if n == 0 {
            return;
        }
        if self.cur != 0 {
            self.counts.push(self.run);
            self.run = 0;
            self.cur = 0;
        }
        self.run += n as u32;
    }

    /// The low `nbits` pixels of `word`, lowest bit first.
    #[inline]
    pub(crate) fn word(&mut self, word: u64, nbits: u32) {
        let valid = if nbits == 64 {
            !0u64
        } else {
            (1u64 << nbits) - 1
        };
        if word == self.cur & valid {
            self.run += nbits;
            return;
        }
        let mut diff = (word ^ self.cur) & valid;
        let mut consumed = 0u32;
        while diff != 0 {
            let tz = diff.trailing_zeros();
            self.run += tz - consumed;
            self.counts.push(self.run);
            self.run = 0;
            consumed = tz;
            self.cur = !self.cur;
            diff = !diff & valid & (!0u64 << tz);
        }
        self.run += nbits - consumed;
    }

    /// The counts, with the last run.
    pub(crate) fn finish(mut self) -> Vec<u32> {
        self.counts.push(self.run);
        self.counts
    }
}

/// Sets bits `b0..b1` of a packed word slice.
pub(crate) fn set_bits(words: &mut [u64], b0: usize, b1: usize) {
    if b0 >= b1 {
        return;
    }
    let w0 = b0 / 64;
    let w1 = (b1 - 1) / 64;
    let lo = !0u64 << (b0 % 64);
    let hi = !0u64 >> (63 - (b1 - 1) % 64);
    if w0 == w1 {
        words[w0] |= lo & hi;
        return;
    }
    words[w0] |= lo;
    for w in &mut words[w0 + 1..w1] {
        *w = !0;
    }
    words[w1] |= hi;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose64_moves_every_bit() {
        for (r, c) in [(0, 0), (0, 63), (63, 0), (5, 40), (33, 2), (63, 63)] {
            let mut a = [0u64; 64];
            a[r] = 1u64 << c;
            transpose64(&mut a);
            for (i, &w) in a.iter().enumerate() {
                let want = if i == c { 1u64 << r } else { 0 };
                assert_eq!(w, want, "bit ({r},{c}) row {i}");
            }
        }
    }

    #[test]
    fn set_bits_ranges() {
        let mut w = [0u64; 3];
        set_bits(&mut w, 3, 130);
        assert_eq!(w[0], !0u64 << 3);
        assert_eq!(w[1], !0u64);
        assert_eq!(w[2], 0b11);
        let mut v = [0u64; 1];
        set_bits(&mut v, 0, 64);
        assert_eq!(v[0], !0u64);
    }
}
