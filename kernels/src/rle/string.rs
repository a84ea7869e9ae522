//! pycocotools' compressed counts string: each value (a count, or for
//! index > 2 its difference from the count two places back) is written
//! little-endian in 5-bit groups, one character per group, bit 5 marking
//! "more groups follow", bit 4 of the last group the sign, offset by 48
//! (so every character is in `'0'..='o'`).

use crate::error::{KernelError, Result};

/// Longest accepted value: 12 groups = 60 bits.
const MAX_GROUPS: u32 = 12;

/// `rleToString`.
pub(crate) fn counts_to_string(counts: &[u32]) -> String {
    let mut s = Vec::with_capacity(counts.len() * 2);
    for (i, &c) in counts.iter().enumerate() {
        let mut x = c as i64;
        if i > 2 {
            x -= counts[i - 2] as i64;
        }
        loop {
            let mut ch = (x & 0x1f) as u8;
            x >>= 5;
            let more = if ch & 0x10 != 0 { x != -1 } else { x != 0 };
            if more {
                ch |= 0x20;
            }
            s.push(ch + 48);
            if !more {
                break;
            }
        }
    }
    // Every byte is in 48..=111, hence ASCII.
    String::from_utf8(s).unwrap_or_default()
}

/// `rleFrString`, with every malformed input reported instead of read past.
pub(crate) fn string_to_counts(s: &[u8]) -> Result<Vec<u32>> {
    let mut counts: Vec<u32> = Vec::with_capacity(s.len());
    let mut p = 0usize;
    while p < s.len() {
        let start = p;
        let mut x: i64 = 0;
        let mut k: u32 = 0;
        loop {
            let Some(&b) = s.get(p) else {
                return Err(KernelError::InvalidRle(format!(
                    "counts string ends inside the value starting at byte {start}"
                )));
            };
            if !(48..=111).contains(&b) {
                return Err(KernelError::InvalidRle(format!(
                    "byte {b:#04x} at offset {p} is outside '0'..='o'"
                )));
            }
            if k >= MAX_GROUPS {
                return Err(KernelError::InvalidRle(format!(
                    "value starting at byte {start} has more than {MAX_GROUPS} groups (overflow)"
                )));
            }
            let c = (b - 48) as i64;
            x |= (c & 0x1f) << (5 * k);
            let more = c & 0x20 != 0;
            p += 1;
            k += 1;
            if !more {
                if c & 0x10 != 0 {
                    x |= -1i64 << (5 * k);
                }
                break;
            }
        }
        let m = counts.len();
        if m > 2 {
            x += counts[m - 2] as i64;
        }
        if !(0..=u32::MAX as i64).contains(&x) {
            return Err(KernelError::InvalidRle(format!(
                "run {m} (from byte {start}) decodes to {x}, outside 0..=u32::MAX"
            )));
        }
        counts.push(x as u32);
    }
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_small() {
        let c = vec![0, 20, 40, 10, 72, 6, 3, 0, 4_000_000_000];
        let s = counts_to_string(&c);
        assert_eq!(string_to_counts(s.as_bytes()).unwrap(), c);
    }

    #[test]
    fn rejects_garbage() {
        assert!(string_to_counts(b"0\x00").is_err());
        assert!(string_to_counts(b"p").is_err());
        assert!(string_to_counts(b"P").is_err()); // 'P' = 80: more bit set, then end
        assert!(string_to_counts(b"oooooooooooooo1").is_err());
        assert!(string_to_counts(b"@").is_err()); // "@" = -16: negative count
        assert_eq!(string_to_counts(b"").unwrap(), Vec::<u32>::new());
    }
}
