//! The one random generator of grifdata: SplitMix64 (Steele, Lea, Flood 2014), fully
//! specified here so that every seeded output is byte-identical across platforms and
//! dependency upgrades (a library RNG may change its stream between versions).
//!
//! **This stream is part of grifdata's output.** Synthetic worlds and their episodes
//! (`grifdata-sim`), plans (`grifdata-plan`), model initialization and augmentation
//! (`grifdata-train`) all draw from it. Changing a constant, the seeding or a bounded draw
//! changes every seeded dataset, plan and result; the golden values in the tests below
//! fail when it changes, on purpose.

/// SplitMix64. Independent streams of one seed come from [`Rng::new`]'s `stream` argument or
/// from [`Rng::fork`].
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator for `stream` of `seed` (independent streams for batches, goals, scenes).
    #[must_use]
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut r = Rng(seed ^ stream.wrapping_mul(0xA076_1D64_78BD_642F));
        r.next_u64();
        r
    }

    /// A child generator for sub-stream `salt`; advances this one by one draw.
    #[must_use]
    pub fn fork(&mut self, salt: u64) -> Self {
        Self::new(self.next_u64(), salt)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// Uniform in `0..n`, 0 when `n` is 0 (Lemire's multiply-shift; the bias is below
    /// `n / 2^64`).
    pub fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.next_u64()) * u128::from(n)) >> 64) as u64
    }

    /// A uniform index into a slice of `len` items ([`Rng::below`]).
    pub fn index(&mut self, len: usize) -> usize {
        self.below(len as u64) as usize
    }

    /// Fisher-Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u64 + 1) as usize;
            items.swap(i, j);
        }
    }
}

/// FNV-1a of a string, to derive a stream from a stable id (an episode's).
#[must_use]
pub fn fnv1a(text: &str) -> u64 {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01B3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stream itself: these values must never change (see the module docs).
    #[test]
    fn the_stream_matches_its_golden_values() {
        let mut r = Rng::new(0, 0);
        assert_eq!(
            [r.next_u64(), r.next_u64(), r.next_u64()],
            [
                0x6e78_9e6a_a1b9_65f4,
                0x06c4_5d18_8009_454f,
                0xf88b_b8a8_724c_81ec
            ]
        );
        let mut r = Rng::new(42, 7);
        let draws: Vec<u64> = (0..8).map(|_| r.below(10)).collect();
        assert_eq!(draws, [0, 7, 2, 0, 3, 2, 0, 3]);
        assert_eq!(
            Rng::new(1, 2).unit().to_bits(),
            0.927_000_611_016_235_9_f64.to_bits()
        );
        assert_eq!(fnv1a("episode-0"), 0xd9f3_618d_c2d7_5aa7);
    }

    #[test]
    fn streams_are_reproducible_distinct_and_uniform() {
        let a: Vec<u64> = (0..4).map(|_| Rng::new(1, 2).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(Rng::new(1, 2).next_u64(), Rng::new(1, 3).next_u64());
        assert_ne!(Rng::new(1, 2).next_u64(), Rng::new(2, 2).next_u64());
        let mut parent = Rng::new(5, 0);
        assert_ne!(parent.fork(1).next_u64(), parent.fork(1).next_u64());
        assert_eq!(Rng::new(3, 0).below(0), 0);
        let mut r = Rng::new(7, 0);
        let mut counts = [0u32; 5];
        for _ in 0..50_000 {
            counts[r.index(5)] += 1;
        }
        for c in counts {
            assert!((9_500..10_500).contains(&c), "{counts:?}");
        }
    }
}
