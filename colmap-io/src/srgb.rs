//! The sRGB transfer curve (IEC 61966-2-1), between encoded values and linear light.
//!
//! The highlight-removal method is linear in radiance, while 8-bit and 16-bit image files hold sRGB-encoded
//! values: every integer pixel goes through [`linear_from_srgb`] on read and [`srgb_from_linear`] on write.
//! The curve is the standard's piecewise one: a straight segment of slope 12.92 near black and a 2.4 power above
//! it (encoded threshold 0.04045, linear threshold 0.0031308), not the pure 2.2 gamma some tools use.
//!
//! The standard's two pieces miss each other slightly at the switch (the power curve starts about 2e-7 below the
//! line when decoding, 4e-6 below when encoding), which would make the curve step backwards there. Here the power
//! piece is held at the line's value at the switch until it catches up: the curve becomes monotone and
//! continuous, and no 8-bit or 16-bit code changes.
//!
//! The 8-bit and 16-bit decoders read from tables built once on first use (256 and 65 536 entries), since a
//! `powf` per channel per pixel dominates the cost of decoding an image otherwise.

use std::sync::OnceLock;

/// Encoded value at which the standard switches from the linear segment to the power curve.
const SRGB_THRESHOLD: f32 = 0.04045;
/// Linear value at which the standard switches from the linear segment to the power curve.
const LINEAR_THRESHOLD: f32 = 0.003_130_8;

/// Linear light from one sRGB-encoded value (nominal range 0..=1).
///
/// Values outside 0..=1 follow the curve's own formula (linear segment below zero, power curve above one), so
/// the function is monotone on the whole real line and never yields NaN for a finite input.
///
/// ```
/// use colmap_io::srgb::{linear_from_srgb, srgb_from_linear};
/// assert!((linear_from_srgb(0.5) - 0.2140).abs() < 1e-4);
/// assert!((srgb_from_linear(linear_from_srgb(0.73)) - 0.73).abs() < 1e-6);
/// ```
pub fn linear_from_srgb(encoded: f32) -> f32 {
    if encoded <= SRGB_THRESHOLD {
        encoded / 12.92
    } else {
        let power = ((encoded + 0.055) / 1.055).powf(2.4);
        let floor = SRGB_THRESHOLD / 12.92;
        // Written as a comparison, not `max`, so that NaN stays NaN.
        if power < floor {
            floor
        } else {
            power
        }
    }
}

/// The sRGB-encoded value (nominal range 0..=1) of one linear-light value.
///
/// The inverse of [`linear_from_srgb`]; values outside 0..=1 are extended the same way, never clamped here
/// (clamping belongs to the integer encoders [`srgb8_from_linear`] and [`srgb16_from_linear`]).
pub fn srgb_from_linear(linear: f32) -> f32 {
    if linear <= LINEAR_THRESHOLD {
        linear * 12.92
    } else {
        let power = 1.055 * linear.powf(1.0 / 2.4) - 0.055;
        let floor = LINEAR_THRESHOLD * 12.92;
        if power < floor {
            floor
        } else {
            power
        }
    }
}

/// Linear light of every 8-bit sRGB code value (256 entries, built once).
pub fn srgb8_table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| {
        (0..=u8::MAX)
            .map(|c| linear_from_srgb(f32::from(c) / 255.0))
            .collect()
    })
}

/// Linear light of every 16-bit sRGB code value (65 536 entries, built once).
pub fn srgb16_table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| {
        (0..=u16::MAX)
            .map(|c| linear_from_srgb(f32::from(c) / 65535.0))
            .collect()
    })
}

/// Every 8-bit code value of a linear encoding over full scale (`c / 255`, 256 entries, built once).
pub fn linear8_table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| (0..=u8::MAX).map(|c| f32::from(c) / 255.0).collect())
}

/// Every 16-bit code value of a linear encoding over full scale (`c / 65535`, 65 536 entries, built once).
pub fn linear16_table() -> &'static [f32] {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| (0..=u16::MAX).map(|c| f32::from(c) / 65535.0).collect())
}

/// Linear light of an 8-bit sRGB code value, from a 256-entry table built once.
pub fn linear_from_srgb8(code: u8) -> f32 {
    srgb8_table()[usize::from(code)]
}

/// Linear light of a 16-bit sRGB code value, from a 65 536-entry table built once.
pub fn linear_from_srgb16(code: u16) -> f32 {
    srgb16_table()[usize::from(code)]
}

/// The 8-bit sRGB code value of a linear value: encoded, clamped to 0..=1, rounded to nearest; NaN gives 0.
///
/// The same code as [`srgb8_from_formula`], found without a `powf`: the curve is monotone, so each code
/// starts at a threshold (the smallest `f32` the formula gives that code), and a table indexed by the
/// value's top bits says which code its bucket of floats starts at (writing an image spent most of its time
/// in `powf` otherwise).
pub fn srgb8_from_linear(linear: f32) -> u8 {
    srgb8_encoder().code(linear)
}

/// The 8-bit sRGB code value of a linear value by the formula: [`srgb_from_linear`], clamped to 0..=1,
/// times 255, rounded to nearest; NaN gives 0.
pub fn srgb8_from_formula(linear: f32) -> u8 {
    unit_to_code(srgb_from_linear(linear), 255.0) as u8
}

/// Bits dropped from an `f32` to find its bucket: buckets of 2^15 floats hold at most two code thresholds.
const BUCKET_SHIFT: u32 = 15;

/// The tables of [`srgb8_from_linear`]; [`Srgb8Encoder::code`] encodes with them, for loops over whole
/// images that look the tables up once (see [`srgb8_encoder`]).
#[derive(Debug)]
pub struct Srgb8Encoder {
    /// Entry `k − 1`: the smallest non-negative `f32` that [`srgb8_from_formula`] maps to `k` or above; entry
    /// 255 is +∞, so that a step from code 255 never passes it.
    thresholds: [f32; 256],
    /// Per bucket of floats (bits `>> BUCKET_SHIFT`, up to 1.0), the code of its first float.
    bucket_start: Vec<u8>,
}

impl Srgb8Encoder {
    /// The code of [`srgb8_from_linear`]. Without a loop or a data-dependent branch in the range 0..1 (an
    /// image's values jump between codes from pixel to pixel, and a mispredicted branch per value had made
    /// encoding an image cost more than compressing it): a bucket holds at most two thresholds, so two
    /// comparisons step from the bucket's first code to the value's.
    #[inline]
    pub fn code(&self, linear: f32) -> u8 {
        let bits = linear.to_bits();
        // Below 1.0's bits: +0 and the positive floats under 1, whose bits order as their values. Negative
        // values, NaN and 1 or more have larger bits and are sorted out by one comparison.
        if bits < ONE_BITS {
            let start = self.bucket_start.get((bits >> BUCKET_SHIFT) as usize);
            let mut code = start.copied().unwrap_or(u8::MAX);
            code += u8::from(linear >= self.thresholds[usize::from(code)]);
            code += u8::from(linear >= self.thresholds[usize::from(code)]);
            code
        } else if linear >= 1.0 {
            u8::MAX
        } else {
            0
        }
    }
}

/// The bits of 1.0 as an `f32`.
const ONE_BITS: u32 = 1.0f32.to_bits();

/// The encoder of [`srgb8_from_linear`], built once on first use.
pub fn srgb8_encoder() -> &'static Srgb8Encoder {
    static ENCODER: OnceLock<Srgb8Encoder> = OnceLock::new();
    ENCODER.get_or_init(|| {
        let mut thresholds = [f32::INFINITY; 256];
        for (k, t) in (1..=255u8).zip(thresholds.iter_mut()) {
            // Bisection over the bit patterns of [0, 1]: code(0) = 0 < k ≤ 255 = code(1).
            let (mut lo, mut hi) = (0u32, ONE_BITS);
            while hi - lo > 1 {
                let mid = lo + (hi - lo) / 2;
                if srgb8_from_formula(f32::from_bits(mid)) >= k {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            *t = f32::from_bits(hi);
        }
        let bucket_start = (0..=(ONE_BITS >> BUCKET_SHIFT))
            .map(|b| {
                let first = f32::from_bits(b << BUCKET_SHIFT);
                thresholds[..255].partition_point(|&t| t <= first) as u8
            })
            .collect();
        Srgb8Encoder {
            thresholds,
            bucket_start,
        }
    })
}

/// The 16-bit sRGB code value of a linear value: encoded, clamped to 0..=1, rounded to nearest; NaN gives 0.
pub fn srgb16_from_linear(linear: f32) -> u16 {
    unit_to_code(srgb_from_linear(linear), 65535.0) as u16
}

/// A value in 0..=1 scaled to `0..=max` and rounded to nearest (NaN → 0); the result fits the target type.
pub(crate) fn unit_to_code(value: f32, max: f32) -> u32 {
    if value.is_nan() {
        return 0;
    }
    // `as` from a float saturates, and the clamp keeps the value inside `0..=max` anyway.
    (value.clamp(0.0, 1.0) * max).round() as u32
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // Tests may unwrap (project rule); library code never does.
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn known_values() {
        assert_eq!(linear_from_srgb(0.0), 0.0);
        assert!((linear_from_srgb(1.0) - 1.0).abs() < 1e-6);
        assert!((srgb_from_linear(1.0) - 1.0).abs() < 1e-6);
        // Mid grey: sRGB 0.5 is about 21.4 % linear light.
        assert!((linear_from_srgb(0.5) - 0.214_041).abs() < 1e-5);
        // 18 % grey encodes to about 0.461.
        assert!((srgb_from_linear(0.18) - 0.461_356).abs() < 1e-5);
        // Linear segment.
        assert!((linear_from_srgb(0.04) - 0.04 / 12.92).abs() < 1e-9);
        assert!((srgb_from_linear(0.002) - 0.002 * 12.92).abs() < 1e-9);
        // 8-bit code 128 → 0.2158605.
        assert!((linear_from_srgb8(128) - 0.215_860_5).abs() < 1e-6);
        assert_eq!(linear_from_srgb8(0), 0.0);
        assert!((linear_from_srgb8(255) - 1.0).abs() < 1e-6);
        assert!((linear_from_srgb16(65535) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn curve_is_continuous_at_the_threshold() {
        let below = linear_from_srgb(SRGB_THRESHOLD);
        let above = linear_from_srgb(SRGB_THRESHOLD + 1e-7);
        assert!((below - above).abs() < 1e-6);
        let below = srgb_from_linear(LINEAR_THRESHOLD);
        let above = srgb_from_linear(LINEAR_THRESHOLD + 1e-9);
        assert!((below - above).abs() < 1e-5);
    }

    #[test]
    fn every_8_bit_code_round_trips() {
        for code in 0..=u8::MAX {
            assert_eq!(
                srgb8_from_linear(linear_from_srgb8(code)),
                code,
                "code {code}"
            );
        }
    }

    #[test]
    fn the_table_encoder_gives_the_formula_code() {
        let encoder = srgb8_encoder();
        // Around every threshold, ulp by ulp.
        for &t in &encoder.thresholds[..255] {
            let bits = t.to_bits();
            for b in bits.saturating_sub(64)..=bits + 64 {
                let x = f32::from_bits(b);
                assert_eq!(srgb8_from_linear(x), srgb8_from_formula(x), "at {x:e}");
            }
        }
        // At every bucket's first and last float, and outside the range.
        for b in 0..encoder.bucket_start.len() as u32 {
            for x in [b << BUCKET_SHIFT, ((b + 1) << BUCKET_SHIFT) - 1].map(f32::from_bits) {
                assert_eq!(srgb8_from_linear(x), srgb8_from_formula(x), "at {x:e}");
            }
        }
        for x in [
            f32::NAN,
            -0.0,
            -1.0,
            f32::NEG_INFINITY,
            1.0,
            1.5,
            f32::INFINITY,
            f32::MIN_POSITIVE,
        ] {
            assert_eq!(srgb8_from_linear(x), srgb8_from_formula(x), "at {x:e}");
        }
        // No bucket spans more thresholds than the scan expects to walk.
        for w in encoder.bucket_start.windows(2) {
            assert!(w[1] - w[0] <= 2, "{w:?}");
        }
    }

    /// Every float of [0, 1] (about 10^9; seconds in a release build, run with `--ignored`).
    #[test]
    #[ignore = "exhaustive: cargo test --release -p colmap-io -- --ignored every_unit_float"]
    fn every_unit_float_encodes_as_the_formula_does() {
        for b in 0..=1.0f32.to_bits() {
            let x = f32::from_bits(b);
            assert_eq!(srgb8_from_linear(x), srgb8_from_formula(x), "at {x:e}");
        }
    }

    proptest! {
        #[test]
        fn table_and_formula_agree_everywhere(bits in any::<u32>()) {
            let x = f32::from_bits(bits);
            prop_assert_eq!(srgb8_from_linear(x), srgb8_from_formula(x));
        }

        #[test]
        fn table_and_formula_agree_on_the_unit_range(x in 0.0f32..=1.0) {
            prop_assert_eq!(srgb8_from_linear(x), srgb8_from_formula(x));
        }
    }

    #[test]
    fn every_16_bit_code_round_trips() {
        for code in 0..=u16::MAX {
            assert_eq!(
                srgb16_from_linear(linear_from_srgb16(code)),
                code,
                "code {code}"
            );
        }
    }

    #[test]
    fn tables_are_monotone() {
        for code in 1..=u8::MAX {
            assert!(linear_from_srgb8(code) > linear_from_srgb8(code - 1));
        }
        for code in 1..=u16::MAX {
            assert!(linear_from_srgb16(code) > linear_from_srgb16(code - 1));
        }
    }

    #[test]
    fn monotone_across_the_switch() {
        let mut previous = f32::NEG_INFINITY;
        let mut v = SRGB_THRESHOLD - 1e-4;
        while v < SRGB_THRESHOLD + 1e-4 {
            let l = linear_from_srgb(v);
            assert!(l >= previous, "decode steps back at {v}");
            previous = l;
            v = v.next_up();
        }
        let mut previous = f32::NEG_INFINITY;
        let mut v = LINEAR_THRESHOLD - 1e-5;
        while v < LINEAR_THRESHOLD + 1e-5 {
            let s = srgb_from_linear(v);
            assert!(s >= previous, "encode steps back at {v}");
            previous = s;
            v = v.next_up();
        }
        assert!(linear_from_srgb(f32::NAN).is_nan());
        assert!(srgb_from_linear(f32::NAN).is_nan());
    }

    #[test]
    fn integer_encoders_clamp_and_reject_nan() {
        assert_eq!(srgb8_from_linear(-1.0), 0);
        assert_eq!(srgb8_from_linear(7.0), 255);
        assert_eq!(srgb8_from_linear(f32::NAN), 0);
        assert_eq!(srgb8_from_linear(f32::INFINITY), 255);
        assert_eq!(srgb16_from_linear(2.0), 65535);
        assert_eq!(srgb16_from_linear(f32::NEG_INFINITY), 0);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        #[test]
        fn round_trip_in_unit_range(v in 0.0f32..=1.0) {
            let back = srgb_from_linear(linear_from_srgb(v));
            prop_assert!((back - v).abs() < 2e-6, "{} -> {}", v, back);
            let back = linear_from_srgb(srgb_from_linear(v));
            prop_assert!((back - v).abs() < 2e-6, "{} -> {}", v, back);
        }

        #[test]
        fn monotone(a in -2.0f32..4.0, b in -2.0f32..4.0) {
            let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
            prop_assert!(linear_from_srgb(lo) <= linear_from_srgb(hi));
            prop_assert!(srgb_from_linear(lo) <= srgb_from_linear(hi));
        }
    }
}
