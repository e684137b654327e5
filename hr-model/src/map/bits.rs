//! Word-wide reads of per-grid bit sets: one map row's stretch of grids as
//! the bits of a `u64`, so a window over the map tests 11 grids at a time
//! instead of one (observations, `controller/src/observe.rs`).

use fixedbitset::FixedBitSet;

/// The `len` (at most 64) bits of `set` from bit `start`: bit i of the
/// result is bit `start + i` of the set, 0 past its end.
pub fn bit_span(set: &FixedBitSet, start: usize, len: usize) -> u64 {
    assert!(len <= 64, "a span of {len} bits does not fit a u64");
    const BITS: usize = usize::BITS as usize;
    let words = set.as_slice();
    let (mut out, mut got) = (0u64, 0usize);
    // Two iterations at most with 64-bit words.
    while got < len {
        let at = start + got;
        let (w, b) = (at / BITS, at % BITS);
        let take = (BITS - b).min(len - got);
        let word = words.get(w).map_or(0, |&x| (x >> b) as u64);
        out |= (word & low_bits(take)) << got;
        got += take;
    }
    out
}

/// The lowest `len` (at most 64) bits set.
pub fn low_bits(len: usize) -> u64 {
    if len >= 64 { u64::MAX } else { (1 << len) - 1 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spans_read_the_bits_one_by_one_would() {
        let mut set = FixedBitSet::with_capacity(300);
        for i in [0, 1, 5, 63, 64, 65, 127, 128, 200, 299] {
            set.insert(i);
        }
        for start in 0..310 {
            for len in [0, 1, 11, 30, 63, 64] {
                let want = (0..len)
                    .filter(|&i| set.contains(start + i))
                    .fold(0u64, |m, i| m | 1 << i);
                assert_eq!(bit_span(&set, start, len), want, "start {start} len {len}");
            }
        }
    }
}
