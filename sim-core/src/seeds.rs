//! Seed derivation: every random stream in meander (a cell's discs, a tracer's start,
//! its exit angles) is a pure function of the user's seed and a name, so results do
//! not depend on thread count, scheduling or interruptions.

use rand::SeedableRng;
use rand_pcg::Pcg64;

/// Stream names for [`derive`].
pub mod stream {
    pub const DISORDER: u64 = 0x6469_736f_7264_6572; // "disorder"
    pub const START: u64 = 0x0073_7461_7274; // "start"
}

#[inline]
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A child seed for `(seed, stream, index)`.
pub fn derive(seed: u64, stream: u64, index: u64) -> u64 {
    let a = mix(seed.wrapping_add(0x9E37_79B9_7F4A_7C15));
    let b = mix(a ^ stream.wrapping_mul(0xD6E8_FEB8_6659_FD93));
    mix(b ^ index.wrapping_mul(0xA076_1D64_78BD_642F))
}

/// The PCG64 generator a tracer draws its start and exit angles from.
pub fn tracer_rng(start_seed: u64) -> Pcg64 {
    Pcg64::seed_from_u64(start_seed)
}

/// SplitMix64: tiny, fast, and good enough to place the discs of one cell.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }
    pub fn for_cell(seed: u64, x: i64, y: i64) -> Self {
        SplitMix64(derive(seed, x as u64, y as u64))
    }
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        mix(self.0)
    }
    /// Uniform in `[0, 1)` with 53 random bits.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}
