//! OpenEXR's run-length compression of one block of scan lines, as `exr` (and OpenEXR's `ImfRle.cpp`) makes
//! it, byte for byte, at a fraction of the time.
//!
//! Why our own: `exr` copies a block four times on the way (a clone, the endian conversion, the byte
//! separation, the token packing) and packs the tokens a byte at a time with bounds checks, about half a
//! second of CPU per 24-Mpixel float image, two per view at full resolution. Here the block is separated and
//! delta-coded in two passes over it, and the packer looks for the next run eight bytes at a time.
//!
//! The format (OpenEXR's file layout, "RLE compression"): the block's little-endian bytes are split into
//! the even-indexed bytes followed by the odd-indexed ones; each byte after the first is replaced by its
//! difference from the one before plus 128 (mod 256); the result is cut into tokens: a run of 3 to 128 equal
//! bytes is the byte `length − 1` and the value, anything else a byte `−length` (1 to 127) and the bytes as
//! they are. Where the tokens are not shorter than the block, the block is stored raw.

/// The shortest run packed as a run.
const MIN_RUN: usize = 3;
/// The longest run and the longest literal of one token.
const MAX_RUN: usize = 127;

/// The buffers [`rle_block_from_raw`] reuses from one block to the next.
#[derive(Debug, Default)]
pub(crate) struct RleScratch {
    separated: Vec<u8>,
    predicted: Vec<u8>,
}

/// The RLE-compressed form of `raw_le` (one block's bytes in the file's order, little endian), or `raw_le`
/// itself where compression would not make it shorter (as the format and `exr` store such blocks).
pub(crate) fn rle_block_from_raw(raw_le: &[u8], scratch: &mut RleScratch) -> Vec<u8> {
    predicted_into(raw_le, scratch);
    let packed = tokens_from_predicted(&scratch.predicted);
    if packed.len() < raw_le.len() {
        packed
    } else {
        raw_le.to_vec()
    }
}

/// The separated, delta-coded bytes of `raw` into `scratch.predicted`: first the even-indexed bytes, then
/// the odd ones, each byte after the first as `b[i] − b[i − 1] + 128`.
fn predicted_into(raw: &[u8], scratch: &mut RleScratch) {
    let n = raw.len();
    let RleScratch {
        separated,
        predicted,
    } = scratch;
    separated.clear();
    separated.resize(n, 0);
    predicted.clear();
    predicted.resize(n, 0);
    if n == 0 {
        return;
    }
    let (even, odd) = separated.split_at_mut(n.div_ceil(2));
    // Sixteen bytes at a time as two words: the even bytes of each word packed into its low half by
    // masks and shifts, the odd ones likewise from the word shifted down a byte.
    let blocks = n / 16;
    for ((raw16, e8), o8) in raw
        .chunks_exact(16)
        .zip(even.chunks_exact_mut(8))
        .zip(odd.chunks_exact_mut(8))
    {
        let (lo, hi) = (word_at(raw16, 0), word_at(raw16, 8));
        let e = evens_of(lo) | evens_of(hi) << 32;
        let o = evens_of(lo >> 8) | evens_of(hi >> 8) << 32;
        e8.copy_from_slice(&e.to_le_bytes());
        o8.copy_from_slice(&o.to_le_bytes());
    }
    for (i, &b) in raw.iter().enumerate().skip(16 * blocks) {
        if i % 2 == 0 {
            even[i / 2] = b;
        } else {
            odd[i / 2] = b;
        }
    }
    predicted[0] = separated[0];
    for ((p, &b), &before) in predicted[1..]
        .iter_mut()
        .zip(&separated[1..])
        .zip(&separated[..])
    {
        *p = b.wrapping_sub(before).wrapping_add(128);
    }
}

/// The little-endian word of the eight bytes of `d` from `at`.
#[inline(always)]
fn word_at(d: &[u8], at: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&d[at..at + 8]);
    u64::from_le_bytes(b)
}

/// Bytes 0, 2, 4 and 6 of `x` (little endian) as the low four bytes of the result.
#[inline(always)]
fn evens_of(x: u64) -> u64 {
    let x = x & 0x00FF_00FF_00FF_00FF;
    let x = (x | x >> 8) & 0x0000_FFFF_0000_FFFF;
    (x | x >> 16) & 0x0000_0000_FFFF_FFFF
}

/// How many bytes from `start` (at least 1, below `end`) equal `d[start]`.
fn run_length(d: &[u8], start: usize, end: usize) -> usize {
    let value = d[start];
    let broadcast = u64::from(value) * 0x0101_0101_0101_0101;
    let mut i = start + 1;
    // Eight at a time: the lowest non-zero byte of the word xor the value is the first that differs.
    while i + 8 <= end {
        let v = word_at(d, i) ^ broadcast;
        if v != 0 {
            return i + (v.trailing_zeros() / 8) as usize - start;
        }
        i += 8;
    }
    while i < end && d[i] == value {
        i += 1;
    }
    i - start
}

/// The first `i` in `from..to` where `d[i] == d[i + 1] == d[i + 2]` (all three inside `d`), or `to`.
fn next_triple(d: &[u8], from: usize, to: usize) -> usize {
    const ONES: u64 = 0x0101_0101_0101_0101;
    const HIGHS: u64 = 0x8080_8080_8080_8080;
    let mut i = from;
    // Eight starting positions at once: a zero byte of (x ^ y) | (y ^ z) marks a triple; the lowest byte the
    // zero-byte test flags is always a true zero.
    while i + 10 <= d.len() && i + 8 <= to {
        let (x, y, z) = (word_at(d, i), word_at(d, i + 1), word_at(d, i + 2));
        let v = (x ^ y) | (y ^ z);
        let zero = v.wrapping_sub(ONES) & !v & HIGHS;
        if zero != 0 {
            return i + (zero.trailing_zeros() / 8) as usize;
        }
        i += 8;
    }
    while i < to {
        if i + 2 < d.len() && d[i] == d[i + 1] && d[i + 1] == d[i + 2] {
            return i;
        }
        i += 1;
    }
    to
}

/// The tokens of the delta-coded bytes `d`, exactly as OpenEXR's and `exr`'s packer cut them: a run as
/// soon as three equal bytes start, else a literal up to the next such start (at most 127 bytes).
fn tokens_from_predicted(d: &[u8]) -> Vec<u8> {
    let n = d.len();
    let mut out = Vec::with_capacity(n + n / 64 + 2);
    let mut start = 0;
    while start < n {
        let value = d[start];
        let run = run_length(d, start, (start + MAX_RUN + 1).min(n));
        if run >= MIN_RUN {
            out.push((run - 1) as u8);
            out.push(value);
            start += run;
        } else {
            // The literal goes on past the short run until three equal bytes start, and holds at least it.
            let end = next_triple(d, start + run, (start + MAX_RUN).min(n));
            out.push((end - start).wrapping_neg() as u8);
            out.extend_from_slice(&d[start..end]);
            start = end;
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may unwrap (project rule)
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The packer as `exr` writes it (its `pack_rle_tokens`, a port of OpenEXR's `rleCompress`), the
    /// reference ours is held to.
    fn tokens_one_byte_at_a_time(d: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let (mut start, mut end) = (0usize, 1usize);
        while start < d.len() {
            while end < d.len() && d[start] == d[end] && end - start < MAX_RUN + 1 {
                end += 1;
            }
            if end - start >= MIN_RUN {
                out.push((end - start - 1) as u8);
                out.push(d[start]);
                start = end;
            } else {
                while end < d.len()
                    && (end + 1 >= d.len()
                        || d[end] != d[end + 1]
                        || end + 2 >= d.len()
                        || d[end + 1] != d[end + 2])
                    && end - start < MAX_RUN
                {
                    end += 1;
                }
                out.push((start as i32 - end as i32) as u8);
                out.extend_from_slice(&d[start..end]);
                start = end;
                end += 1;
            }
        }
        out
    }

    /// The inverse of the format, to read back what was packed.
    fn raw_from_block(block: &[u8], n: usize) -> Vec<u8> {
        if block.len() == n {
            return block.to_vec();
        }
        let mut d = Vec::new();
        let mut i = 0;
        while i < block.len() {
            let count = block[i] as i8;
            if count < 0 {
                let len = usize::from(count.unsigned_abs());
                d.extend_from_slice(&block[i + 1..i + 1 + len]);
                i += 1 + len;
            } else {
                d.extend(std::iter::repeat_n(block[i + 1], count as usize + 1));
                i += 2;
            }
        }
        for k in 1..d.len() {
            d[k] = d[k].wrapping_add(d[k - 1]).wrapping_sub(128);
        }
        let half = n.div_ceil(2);
        (0..n)
            .map(|k| {
                if k % 2 == 0 {
                    d[k / 2]
                } else {
                    d[half + k / 2]
                }
            })
            .collect()
    }

    /// Bytes with runs: each of `parts` is a value and how often it repeats.
    fn bytes_of(parts: &[(u8, usize)]) -> Vec<u8> {
        parts
            .iter()
            .flat_map(|&(v, k)| std::iter::repeat_n(v, k))
            .collect()
    }

    proptest! {
        #[test]
        fn tokens_are_those_of_the_byte_at_a_time_packer(
            parts in proptest::collection::vec((0u8..4, 1usize..200), 0..40),
        ) {
            let d = bytes_of(&parts);
            prop_assert_eq!(tokens_from_predicted(&d), tokens_one_byte_at_a_time(&d));
        }

        #[test]
        fn blocks_read_back_to_their_bytes(
            parts in proptest::collection::vec((any::<u8>(), 1usize..9), 0..200),
        ) {
            let raw = bytes_of(&parts);
            let block = rle_block_from_raw(&raw, &mut RleScratch::default());
            prop_assert!(block.len() <= raw.len());
            prop_assert_eq!(raw_from_block(&block, raw.len()), raw);
        }
    }

    #[test]
    fn the_edges_of_runs_and_literals_are_the_reference_packer_s() {
        let mut cases: Vec<Vec<u8>> =
            vec![vec![], vec![7], vec![7, 7], vec![7, 7, 7], vec![1, 2, 2]];
        // Runs and literals at their longest and one past, and triples at every offset of a word.
        for len in [126usize, 127, 128, 129, 255, 256, 257] {
            cases.push(vec![9; len]);
            cases.push((0..len).map(|i| i as u8).collect());
        }
        for offset in 0..20 {
            let mut d: Vec<u8> = (0..40).map(|i| (i * 37) as u8).collect();
            d[offset..offset + 3].fill(200);
            cases.push(d);
        }
        for d in &cases {
            assert_eq!(
                tokens_from_predicted(d),
                tokens_one_byte_at_a_time(d),
                "{d:?}"
            );
        }
    }
}
