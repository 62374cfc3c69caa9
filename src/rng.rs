//! Per-environment random streams: PCG32 (32-bit LCG state, RXS-M-XS output) with a distinct odd
//! increment per environment. 32-bit arithmetic only, so `shaders/rng.wgsl` computes the very same
//! numbers on the GPU. Implements [`rand::RngCore`] so it plugs into `rand`'s distributions.

use rand::RngCore;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pcg32 {
    pub state: u32,
    pub inc: u32,
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Pcg32 {
    /// The stream of environment `env` under `seed`.
    pub fn for_env(seed: u64, env: u64) -> Pcg32 {
        let h = splitmix64(seed ^ splitmix64(env.wrapping_add(0x5eed)));
        Pcg32 {
            state: h as u32,
            inc: ((h >> 32) as u32) | 1,
        }
    }

    #[inline(always)]
    pub fn draw(&mut self) -> u32 {
        let old = self.state;
        self.state = old.wrapping_mul(747_796_405).wrapping_add(self.inc);
        let word = ((old >> ((old >> 28) + 4)) ^ old).wrapping_mul(277_803_737);
        (word >> 22) ^ word
    }

    /// Uniform in [0, 1) with 24 random bits.
    #[inline(always)]
    pub fn uniform(&mut self) -> f32 {
        (self.draw() >> 8) as f32 * (1.0 / 16_777_216.0)
    }

    /// Uniform in [-1, 1).
    #[inline(always)]
    pub fn symmetric(&mut self) -> f32 {
        2.0 * self.uniform() - 1.0
    }
}

impl RngCore for Pcg32 {
    fn next_u32(&mut self) -> u32 {
        self.draw()
    }
    fn next_u64(&mut self) -> u64 {
        ((self.draw() as u64) << 32) | self.draw() as u64
    }
    fn fill_bytes(&mut self, dest: &mut [u8]) {
        rand_core_fill(self, dest)
    }
    fn try_fill_bytes(&mut self, dest: &mut [u8]) -> Result<(), rand::Error> {
        rand_core_fill(self, dest);
        Ok(())
    }
}

fn rand_core_fill(r: &mut Pcg32, dest: &mut [u8]) {
    for chunk in dest.chunks_mut(4) {
        let b = r.draw().to_le_bytes();
        chunk.copy_from_slice(&b[..chunk.len()]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_and_repeat() {
        let mut a = Pcg32::for_env(1, 0);
        let mut b = Pcg32::for_env(1, 1);
        let mut a2 = Pcg32::for_env(1, 0);
        let xa: Vec<u32> = (0..8).map(|_| a.draw()).collect();
        let xb: Vec<u32> = (0..8).map(|_| b.draw()).collect();
        let xa2: Vec<u32> = (0..8).map(|_| a2.draw()).collect();
        assert_ne!(xa, xb);
        assert_eq!(xa, xa2);
    }

    #[test]
    fn uniform_mean_is_half() {
        let mut r = Pcg32::for_env(7, 3);
        let n = 100_000;
        let m: f64 = (0..n).map(|_| r.uniform() as f64).sum::<f64>() / n as f64;
        assert!((m - 0.5).abs() < 0.01, "{m}");
        let mut r = Pcg32::for_env(7, 3);
        assert!((0..1000).all(|_| (0.0..1.0).contains(&r.uniform())));
    }
}
