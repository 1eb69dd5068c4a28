//! Deterministic randomness: seeded streams for planning and tokens, and a counter-based hash for
//! per-ray noise (so parallel ray casting gives the same bytes whatever the thread schedule).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Stream ids, so that each part of the generator draws from its own independent sequence.
#[derive(Clone, Copy, Debug)]
pub enum Stream {
    /// The layout of town `n`.
    Town(u64),
    /// The map-expansion tokens of town `n`.
    MapTokens(u64),
    /// The agents of scene `n`.
    Scene(u64),
    /// The table tokens of scene `n`.
    SceneTokens(u64),
    /// Dataset-wide table tokens (sensors, categories, logs, maps).
    DatasetTokens,
    /// The LiDAR model of scene `n` (domain randomisation).
    Sensor(u64),
    /// The paint states of the markings of town `n`.
    Paint(u64),
    /// The road crowns of town `n`.
    Crown(u64),
}

impl Stream {
    fn id(self) -> u64 {
        match self {
            Stream::Town(n) => (1 << 32) | n,
            Stream::MapTokens(n) => (2 << 32) | n,
            Stream::Scene(n) => (3 << 32) | n,
            Stream::SceneTokens(n) => (4 << 32) | n,
            Stream::DatasetTokens => 5 << 32,
            Stream::Sensor(n) => (6 << 32) | n,
            Stream::Paint(n) => (7 << 32) | n,
            Stream::Crown(n) => (8 << 32) | n,
        }
    }
}

/// A seeded random stream with the few draws the generator needs.
#[derive(Clone, Debug)]
pub struct SynthRng(ChaCha8Rng);

impl SynthRng {
    /// The stream `stream` of the dataset seed `seed`.
    pub fn new(seed: u64, stream: Stream) -> Self {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        r.set_stream(stream.id());
        SynthRng(r)
    }

    /// Uniform in `[lo, hi)` (`lo` when the range is empty).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        if hi > lo {
            self.0.random_range(lo..hi)
        } else {
            lo
        }
    }

    /// Uniform integer in `[lo, hi]`.
    pub fn int(&mut self, lo: usize, hi: usize) -> usize {
        if hi > lo {
            self.0.random_range(lo..=hi)
        } else {
            lo
        }
    }

    /// `true` with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.0.random_bool(p.clamp(0.0, 1.0))
    }

    /// An index drawn with the given (non-negative) weights; 0 when all are zero.
    pub fn weighted(&mut self, weights: &[f64]) -> usize {
        let total: f64 = weights.iter().sum();
        if total <= 0.0 {
            return 0;
        }
        let mut x = self.uniform(0.0, total);
        for (i, w) in weights.iter().enumerate() {
            if x < *w {
                return i;
            }
            x -= w;
        }
        weights.len().saturating_sub(1)
    }

    /// A standard normal draw (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1: f64 = self.uniform(f64::MIN_POSITIVE, 1.0);
        let u2: f64 = self.uniform(0.0, 1.0);
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Shuffles a slice in place (Fisher-Yates).
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = self.int(0, i);
            v.swap(i, j);
        }
    }

    /// A nuScenes-style token: 32 lowercase hex digits.
    pub fn token(&mut self) -> String {
        let v: u128 = self.0.random();
        format!("{v:032x}")
    }
}

/// SplitMix64 finaliser: a well-mixed 64-bit hash of `x`.
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A hash of a key and a counter, for per-ray noise.
pub fn hash2(key: u64, counter: u64) -> u64 {
    mix64(key ^ mix64(counter))
}

/// Uniform in `[0, 1)` from the top 24 bits of a hash.
pub fn unit_f32(h: u64) -> f32 {
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// A standard normal value from a hash (Box-Muller over its two halves).
pub fn normal_f32(h: u64) -> f32 {
    let u1 = ((h >> 40) as f32 + 0.5) / (1u64 << 24) as f32;
    let u2 = ((h & 0xFF_FFFF) as f32) / (1u64 << 24) as f32;
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_independent() {
        let mut a = SynthRng::new(7, Stream::Scene(0));
        let mut b = SynthRng::new(7, Stream::Scene(0));
        let mut c = SynthRng::new(7, Stream::Scene(1));
        let ta = a.token();
        assert_eq!(ta, b.token());
        assert_ne!(ta, c.token());
        assert_eq!(ta.len(), 32);
        assert!(ta.chars().all(|ch| ch.is_ascii_hexdigit() && !ch.is_ascii_uppercase()));
    }

    #[test]
    fn hash_noise_has_plausible_moments() {
        let n = 20_000u64;
        let (mut s, mut s2, mut u) = (0.0f64, 0.0f64, 0.0f64);
        for i in 0..n {
            let z = normal_f32(hash2(3, i)) as f64;
            s += z;
            s2 += z * z;
            u += unit_f32(hash2(4, i)) as f64;
        }
        let mean = s / n as f64;
        assert!(mean.abs() < 0.05, "mean {mean}");
        assert!((s2 / n as f64 - 1.0).abs() < 0.05);
        assert!((u / n as f64 - 0.5).abs() < 0.02);
    }
}
