//! Replay buffers: fixed-width f32 rows in a ring (oldest overwritten first), sampled uniformly.
//! D_A holds COMM-slot transitions ⟨o, a, r, o', done, γ^k⟩, D_Ω every option decision
//! ⟨o, ω^n, ω^{n−1}, r_ω, o', done, ω', γ^k⟩ (a TERM decision is one SMDP transition over the whole
//! return). With n-step returns (`train.n_step`) r is the discounted sum over k ≤ n steps, o' the
//! observation k steps later and γ^k the bootstrap's discount (γ for the paper's one-step rows);
//! ω' is the option in force when o' was reached. Each row also carries a `TAUGHT` flag and the teacher's choice in `LABEL`
//! (`policy::teacher`, an aid outside the model): 1 for demonstrations and, with `train.dagger`, for
//! the agent's own transitions relabelled with what the teacher would have done.

use crate::env::{ACT_DIM, OBS_DIM};
use crate::rng::Pcg32;
use anyhow::{ensure, Result};

/// Column layout of a D_A row.
pub mod da {
    use super::*;
    pub const O: usize = 0;
    pub const A: usize = O + OBS_DIM;
    pub const R: usize = A + ACT_DIM;
    pub const O2: usize = R + 1;
    pub const DONE: usize = O2 + OBS_DIM;
    /// Discount of the bootstrap, γ^k.
    pub const DISC: usize = DONE + 1;
    pub const TAUGHT: usize = DISC + 1;
    /// The teacher's unit action u ∈ [−1, 1]^5 (behaviour-cloning target).
    pub const LABEL: usize = TAUGHT + 1;
    pub const WIDTH: usize = LABEL + ACT_DIM;
}

/// Column layout of a D_Ω row.
pub mod dw {
    use super::*;
    pub const O: usize = 0;
    pub const OPT: usize = O + OBS_DIM;
    pub const PREV: usize = OPT + 1;
    pub const R: usize = PREV + 1;
    pub const O2: usize = R + 1;
    pub const DONE: usize = O2 + OBS_DIM;
    /// The option in force when o' was reached (ω^n for one-step rows).
    pub const OPT2: usize = DONE + 1;
    /// Discount of the bootstrap, γ^k.
    pub const DISC: usize = OPT2 + 1;
    pub const TAUGHT: usize = DISC + 1;
    /// The teacher's option (large-margin target).
    pub const LABEL: usize = TAUGHT + 1;
    pub const WIDTH: usize = LABEL + 1;
}

#[derive(Clone, Debug, PartialEq)]
pub struct Replay {
    pub width: usize,
    pub cap: usize,
    pub data: Vec<f32>,
    pub len: usize,
    pub head: usize,
    /// Rows ever pushed.
    pub pushed: u64,
    /// Rows [0, keep) are never overwritten (demonstrations, as in DDPGfD).
    pub keep: usize,
}

impl Replay {
    pub fn new(width: usize, cap: usize) -> Replay {
        Replay {
            width,
            cap,
            data: vec![0.0; width * cap],
            len: 0,
            head: 0,
            pushed: 0,
            keep: 0,
        }
    }

    /// Makes the rows pushed so far permanent (at most half the capacity).
    pub fn protect(&mut self) {
        self.keep = self.len.min(self.cap / 2);
        if self.head < self.keep {
            self.head = self.keep % self.cap;
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn is_full(&self) -> bool {
        self.len == self.cap
    }

    pub fn push(&mut self, row: &[f32]) {
        debug_assert_eq!(row.len(), self.width);
        let w = self.width;
        self.data[self.head * w..(self.head + 1) * w].copy_from_slice(row);
        self.head += 1;
        if self.head == self.cap {
            self.head = self.keep;
        }
        self.len = (self.len + 1).min(self.cap);
        self.pushed += 1;
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.width..(i + 1) * self.width]
    }

    /// `n` rows drawn uniformly with replacement, concatenated.
    pub fn sample(&self, n: usize, rng: &mut Pcg32) -> Vec<f32> {
        assert!(self.len > 0, "sampling an empty buffer");
        let mut out = Vec::with_capacity(n * self.width);
        for _ in 0..n {
            let i = ((rng.draw() as u64 * self.len as u64) >> 32) as usize;
            out.extend_from_slice(self.row(i));
        }
        out
    }

    /// Raw bytes for checkpoints: header (width, cap, len, head, pushed, keep) then the rows.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(48 + self.data.len() * 4);
        for v in [
            self.width as u64,
            self.cap as u64,
            self.len as u64,
            self.head as u64,
            self.pushed,
            self.keep as u64,
        ] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(bytemuck::cast_slice(&self.data));
        b
    }

    pub fn from_bytes(b: &[u8]) -> Result<Replay> {
        ensure!(b.len() >= 48, "replay file too short");
        let h: Vec<u64> = (0..6)
            .map(|i| u64::from_le_bytes(b[i * 8..i * 8 + 8].try_into().expect("8 bytes")))
            .collect();
        let (width, cap) = (h[0] as usize, h[1] as usize);
        ensure!(
            b.len() == 48 + width * cap * 4,
            "replay file has the wrong size"
        );
        let data: Vec<f32> = b[48..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        Ok(Replay {
            width,
            cap,
            data,
            len: h[2] as usize,
            head: h[3] as usize,
            pushed: h[4],
            keep: h[5] as usize,
        })
    }
}

/// Splits sampled rows into the columns [lo, hi) of every row, flattened.
pub fn column(rows: &[f32], width: usize, lo: usize, hi: usize) -> Vec<f32> {
    rows.chunks_exact(width)
        .flat_map(|r| r[lo..hi].iter().copied())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_overwrites_oldest_and_round_trips() {
        let mut r = Replay::new(2, 3);
        for i in 0..5 {
            r.push(&[i as f32, -(i as f32)]);
        }
        assert_eq!(r.len(), 3);
        assert!(r.is_full());
        let mut seen: Vec<f32> = (0..3).map(|i| r.row(i)[0]).collect();
        seen.sort_by(f32::total_cmp);
        assert_eq!(seen, vec![2.0, 3.0, 4.0]);
        let back = Replay::from_bytes(&r.to_bytes()).unwrap();
        assert_eq!(back, r);
        let mut rng = Pcg32::for_env(1, 0);
        let s = r.sample(100, &mut rng);
        assert_eq!(s.len(), 200);
        assert!(s.chunks(2).all(|c| c[0] >= 2.0 && c[1] == -c[0]));
        assert_eq!(column(&s, 2, 1, 2).len(), 100);
    }

    #[test]
    fn protected_rows_survive() {
        let mut r = Replay::new(1, 4);
        r.push(&[-1.0]);
        r.protect();
        for i in 0..10 {
            r.push(&[i as f32]);
        }
        assert_eq!(r.row(0), &[-1.0]);
        let mut rest: Vec<f32> = (1..4).map(|i| r.row(i)[0]).collect();
        rest.sort_by(f32::total_cmp);
        assert_eq!(rest, vec![7.0, 8.0, 9.0]);
        assert_eq!(Replay::from_bytes(&r.to_bytes()).unwrap(), r);
    }
}
