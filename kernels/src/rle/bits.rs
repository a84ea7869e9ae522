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

/// Transposes a bit matrix of `rows` rows × `cols` bits, packed with
/// `src_wpr` words per row (padding bits zero), into `cols` rows × `rows`
/// bits packed with `rows.div_ceil(64)` words per row. Padding bits of the
/// output are zero.
pub(crate) fn transpose_bits(src: &[u64], rows: usize, cols: usize, src_wpr: usize) -> Vec<u64> {
    let dst_wpr = rows.div_ceil(64);
    let mut dst = vec![0u64; dst_wpr * cols];
    let mut block = [0u64; 64];
    for rb in 0..dst_wpr {
        let r0 = rb * 64;
        let nr = (rows - r0).min(64);
        for cb in 0..src_wpr {
            let c0 = cb * 64;
            if c0 >= cols {
                break;
            }
            let nc = (cols - c0).min(64);
            let mut any = 0u64;
            for (r, slot) in block.iter_mut().enumerate() {
                *slot = if r < nr {
                    src[(r0 + r) * src_wpr + cb]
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
                dst[(c0 + c) * dst_wpr + rb] = word;
            }
        }
    }
    dst
}

/// Run lengths of a column-major stream of `cols` columns of `rows` bits
/// each (`wpc` words per column), pycocotools style: the first run counts
/// zeros (possibly 0 long) and the last run is always emitted.
pub(crate) fn scan_runs(buf: &[u64], rows: usize, cols: usize, wpc: usize) -> Vec<u32> {
    let mut counts = Vec::new();
    let mut run: u32 = 0;
    let mut cur: u64 = 0;
    for x in 0..cols {
        let col = &buf[x * wpc..(x + 1) * wpc];
        for (j, &word) in col.iter().enumerate() {
            let nbits = (rows - j * 64).min(64) as u32;
            let valid = if nbits == 64 {
                !0u64
            } else {
                (1u64 << nbits) - 1
            };
            if word == cur & valid {
                run += nbits;
                continue;
            }
            let mut diff = (word ^ cur) & valid;
            let mut consumed = 0u32;
            while diff != 0 {
                let tz = diff.trailing_zeros();
                run += tz - consumed;
                counts.push(run);
                run = 0;
                consumed = tz;
                cur = !cur;
                diff = !diff & valid & (!0u64 << tz);
            }
            run += nbits - consumed;
        }
    }
    counts.push(run);
    counts
}

/// Sets the bits of linear column-major indices `start..end` in a stream
/// of columns of `rows` bits (`wpc` words per column).
pub(crate) fn fill_range(buf: &mut [u64], rows: usize, wpc: usize, start: usize, end: usize) {
    if start >= end || rows == 0 {
        return;
    }
    let xs = start / rows;
    let xe = (end - 1) / rows;
    for x in xs..=xe {
        let y0 = if x == xs { start % rows } else { 0 };
        let y1 = if x == xe { (end - 1) % rows + 1 } else { rows };
        let col = &mut buf[x * wpc..(x + 1) * wpc];
        set_bits(col, y0, y1);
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
