//! The permutohedral lattice's hash table: integer keys of `d` coordinates →
//! dense lattice-point indices in insertion order.
//!
//! densecrf uses linear probing over `short` keys with its own hash; only the
//! *indices* it hands out reach the filter, and they are insertion order in
//! both, so the table's hash and layout are free. Keys are `short` (i16)
//! coordinates as in densecrf (which wraps beyond ±32k lattice units, far
//! outside any image the CRF sees), packed into one fixed-size [`Key`] so a
//! probe is a few word compares.

/// Most coordinates a key holds (features of dimension ≤ 8: densecrf's
/// bilateral kernel has 5, an RGB-D one 6).
pub(crate) const MAX_DIM: usize = 8;

/// A lattice key: up to 8 i16 coordinates, zero-padded, 4 per word.
pub(crate) type Key = [u64; MAX_DIM / 4];

/// Packs `coords` (at most [`MAX_DIM`]) into a [`Key`].
#[inline]
pub(crate) fn pack(coords: &[i16]) -> Key {
    let mut k = [0u64; MAX_DIM / 4];
    for (i, &c) in coords.iter().enumerate().take(MAX_DIM) {
        k[i / 4] |= (c as u16 as u64) << (16 * (i % 4));
    }
    k
}

/// Coordinate `i` of a key.
#[inline]
pub(crate) fn coord(k: &Key, i: usize) -> i16 {
    (k[i / 4] >> (16 * (i % 4))) as u16 as i16
}

/// Open-addressing table (power-of-two capacity, linear probing).
pub(crate) struct LatticeHash {
    keys: Vec<Key>,
    /// `u32::MAX` = empty, else the point's index.
    slots: Vec<u32>,
    mask: usize,
}

const EMPTY: u32 = u32::MAX;

#[inline]
fn hash(key: &Key) -> usize {
    let mut h: u64 = 0;
    for &w in key {
        h = (h ^ w).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        h ^= h >> 29;
    }
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    (h ^ (h >> 32)) as usize
}

impl LatticeHash {
    /// A table sized for about `expected` points (it grows as needed).
    pub(crate) fn new(expected: usize) -> Self {
        let cap = (expected.max(8) * 2).next_power_of_two();
        Self {
            keys: Vec::with_capacity(expected),
            slots: vec![EMPTY; cap],
            mask: cap - 1,
        }
    }

    /// Number of points inserted.
    pub(crate) fn len(&self) -> usize {
        self.keys.len()
    }

    /// The key of point `i`.
    pub(crate) fn key(&self, i: usize) -> &Key {
        &self.keys[i]
    }

    /// Index of `key`, or `None` when absent.
    #[inline]
    pub(crate) fn find(&self, key: &Key) -> Option<u32> {
        let mut h = hash(key) & self.mask;
        loop {
            let e = self.slots[h];
            if e == EMPTY {
                return None;
            }
            if self.keys[e as usize] == *key {
                return Some(e);
            }
            h = (h + 1) & self.mask;
        }
    }

    /// Index of `key`, inserting it (with the next index) when absent.
    pub(crate) fn insert(&mut self, key: &Key) -> u32 {
        if 2 * (self.len() + 1) > self.slots.len() {
            self.grow();
        }
        let mut h = hash(key) & self.mask;
        loop {
            let e = self.slots[h];
            if e == EMPTY {
                let id = self.len() as u32;
                self.keys.push(*key);
                self.slots[h] = id;
                return id;
            }
            if self.keys[e as usize] == *key {
                return e;
            }
            h = (h + 1) & self.mask;
        }
    }

    fn grow(&mut self) {
        let cap = self.slots.len() * 2;
        self.slots = vec![EMPTY; cap];
        self.mask = cap - 1;
        for (i, k) in self.keys.iter().enumerate() {
            let mut h = hash(k) & self.mask;
            while self.slots[h] != EMPTY {
                h = (h + 1) & self.mask;
            }
            self.slots[h] = i as u32;
        }
    }
}
