//! Deterministic parameter initialisation: the same seed gives bit-identical weights on every
//! machine and thread, independent of Burn's process-wide random generator.

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;

/// Re-initialises every float tensor of `module` from `seed`, keyed by the tensor's path, so the
/// result does not depend on traversal order or on other users of Burn's RNG.
///
/// - convolution weights: He-normal, `std = sqrt(2 / fan_in)`; linear (point layer) weights a
///   tenth of that, as its inputs are raw metres;
/// - biases, batch-norm `beta` and `running_mean`: uniform in `[-0.1, 0.1)`;
/// - batch-norm `gamma`: uniform in `[0.8, 1.2)`; `running_var`: uniform in `[0.5, 1.5)`.
///
/// Non-trivial batch-norm statistics make an untrained export exercise the folded
/// normalisation just like a trained one.
pub fn reinit_deterministic<M: Module>(module: M, seed: u64) -> M {
    let mut mapper = SeededInit { seed, path: Vec::new() };
    module.map(&mut mapper)
}

struct SeededInit {
    seed: u64,
    path: Vec<String>,
}

impl ModuleMapper for SeededInit {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let path = self.path.join(".");
        let leaf = self.path.last().map(String::as_str).unwrap_or("");
        let mut rng = SplitMix64::new(self.seed ^ fnv1a(path.as_bytes()));
        param.map(|tensor| {
            let dims = tensor.dims();
            let count: usize = dims.iter().product();
            let values: Vec<f32> = match (leaf, D) {
                ("weight", 4) => {
                    let fan_in = dims[1] * dims[2] * dims[3];
                    let std = (2.0 / fan_in.max(1) as f64).sqrt();
                    (0..count).map(|_| (rng.normal() * std) as f32).collect()
                }
                ("weight", 2) => {
                    // The point layer reads raw metres (|x| up to ~50): a tenth of He's scale
                    // keeps the embeddings, and so the logits, near unit scale.
                    let std = 0.1 * (2.0 / dims[0].max(1) as f64).sqrt();
                    (0..count).map(|_| (rng.normal() * std) as f32).collect()
                }
                ("gamma", _) => (0..count).map(|_| rng.uniform(0.8, 1.2)).collect(),
                ("running_var", _) => (0..count).map(|_| rng.uniform(0.5, 1.5)).collect(),
                _ => (0..count).map(|_| rng.uniform(-0.1, 0.1)).collect(),
            };
            let fresh = Tensor::from_data(TensorData::new(values, dims), &tensor.device());
            // Keep the parameter trainable on an autodiff device.
            if tensor.is_require_grad() {
                fresh.require_grad()
            } else {
                fresh
            }
        })
    }
}

/// 64-bit FNV-1a hash of `bytes` (stable across runs and machines).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    fnv1a_extend(FNV1A_OFFSET, bytes)
}

/// FNV-1a's offset basis: the hash of no bytes.
pub const FNV1A_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// FNV-1a of the bytes hashed into `hash` followed by `bytes` (so a long input can be hashed
/// in pieces: `fnv1a(ab) == fnv1a_extend(fnv1a(a), b)`).
pub fn fnv1a_extend(hash: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(hash, |h, &b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

/// SplitMix64: a small, portable, seedable generator (Steele, Lea, Flood 2014).
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` with 53 bits of precision.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[low, high)`.
    pub fn uniform(&mut self, low: f32, high: f32) -> f32 {
        low + (high - low) * self.unit() as f32
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.unit(); // in (0, 1]
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Uniform integer in `0..n` (`n > 0`; returns 0 for `n == 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        if n == 0 {
            0
        } else {
            self.next_u64() % n
        }
    }
}
