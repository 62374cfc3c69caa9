//! The environment state (MODEL.md §3), its fields listed once: `state_fields!` generates the
//! one-env record [`EnvState`], the struct-of-arrays batch [`BatchState`] with its borrowed,
//! splittable [`BatchView`], and the load/store between them. The GPU side follows from the same
//! list: its SoA words are [`EnvState::words`] field by field, and `src/gpu/shader.rs` writes the
//! WGSL `EnvState` struct with its `load_env`/`store_env` from [`EnvState::FIELDS`].

use super::{EnvParams, COMM};
use crate::scenario::Scenario;
use bytemuck::{Pod, Zeroable};

/// Bits of [`BatchState::flags`].
pub mod flags {
    pub const RETURNING: u32 = 1;
    pub const LANDED_M: u32 = 2;
    pub const LANDED_A: u32 = 4;
    /// The return guard turned a slot into the return home (MODEL.md §3.5).
    pub const GUARDED: u32 = 8;
}

/// Loads/stores one environment's [`EnvState`] at index i of an SoA container with the fields
/// `$f`.
macro_rules! env_state_access {
    ($ty:ty; $($f:ident),*) => {
        impl $ty {
            #[inline(always)]
            pub fn load(&self, i: usize) -> EnvState {
                EnvState { $($f: self.$f[i],)* }
            }

            #[inline(always)]
            pub fn store(&mut self, i: usize, s: &EnvState) {
                $(self.$f[i] = s.$f;)*
            }

            pub fn len(&self) -> usize {
                self.xm.len()
            }

            pub fn is_empty(&self) -> bool {
                self.xm.is_empty()
            }
        }
    };
}

/// Declares the state from its field list (every field an `f32` or a `u32`: one 32-bit word on
/// the GPU, and the same type name in WGSL).
macro_rules! state_fields {
    ($($(#[$m:meta])* $f:ident : $t:ident),* $(,)?) => {
        $crate::wgsl_record! {
            /// One environment's state, loaded from / stored to the SoA arrays around the slot
            /// kernel (the WGSL struct `EnvState`).
            #[derive(Clone, Copy, Debug, PartialEq, Default, Pod, Zeroable)]
            pub struct EnvState { $($(#[$m])* pub $f: $t,)* }
        }

        /// Struct-of-arrays state of N environments.
        #[derive(Clone, Debug, PartialEq, Default, serde::Serialize, serde::Deserialize)]
        pub struct BatchState { $($(#[$m])* pub $f: Vec<$t>,)* }

        /// Mutable borrowed chunk of a [`BatchState`]; splits into disjoint chunks (one per
        /// worker thread) without copying.
        pub struct BatchView<'a> { $(pub $f: &'a mut [$t],)* }

        impl EnvState {
            /// (name, type) of every field, in order; `f32` and `u32` are spelt the same in WGSL.
            pub const FIELDS: &'static [(&'static str, &'static str)] =
                &[$((stringify!($f), stringify!($t)),)*];
        }

        impl BatchState {
            /// `n` environments with every field 0.
            pub fn zeroed(n: usize) -> BatchState {
                BatchState { $($f: vec![<$t>::default(); n],)* }
            }

            pub fn view(&mut self) -> BatchView<'_> {
                BatchView { $($f: &mut self.$f[..],)* }
            }

            /// Whether every field holds `n` environments.
            pub fn holds(&self, n: usize) -> bool {
                true $(&& self.$f.len() == n)*
            }
        }

        impl<'a> BatchView<'a> {
            /// Splits into [0, mid) and [mid, len).
            pub fn split_at(self, mid: usize) -> (BatchView<'a>, BatchView<'a>) {
                $(let $f = self.$f.split_at_mut(mid);)*
                (BatchView { $($f: $f.0,)* }, BatchView { $($f: $f.1,)* })
            }
        }

        env_state_access!(BatchState; $($f),*);
        env_state_access!(BatchView<'_>; $($f),*);
    };
}

state_fields! {
    xm: f32,
    ym: f32,
    xa: f32,
    ya: f32,
    em: f32,
    ea: f32,
    /// Slot index n of the next slot.
    slot: u32,
    /// Option executed in the previous slot.
    prev_opt: u32,
    /// [`flags`] bits.
    flags: u32,
    throughput: f32,
    charges: u32,
    /// UAV-slots that tried to leave the area.
    cross: u32,
    /// COMM slots that were not valid.
    invalid: u32,
    /// Decisions whose actions had a non-finite component.
    nonfinite: u32,
}

/// Bytes of state per environment.
pub const STATE_BYTES_PER_ENV: usize = std::mem::size_of::<EnvState>();

/// 32-bit words of state per environment (one per field: every field is an f32 or a u32).
pub const STATE_WORDS: usize = STATE_BYTES_PER_ENV / 4;

impl EnvState {
    /// Start of an episode: both UAVs at the station with full batteries (MODEL.md §3).
    pub fn initial(sc: &Scenario, p: &EnvParams) -> EnvState {
        EnvState {
            xm: sc.station_x,
            ym: sc.station_y,
            xa: sc.station_x,
            ya: sc.station_y,
            em: p.e_mmax,
            ea: p.e_amax,
            prev_opt: COMM,
            ..EnvState::zeroed()
        }
    }

    /// The fields as 32-bit words (f32 bits), in [`EnvState::FIELDS`] order.
    pub fn words(&self) -> [u32; STATE_WORDS] {
        bytemuck::cast(*self)
    }

    /// The inverse of [`EnvState::words`].
    pub fn from_words(w: [u32; STATE_WORDS]) -> EnvState {
        bytemuck::cast(w)
    }

    /// Index of the field at byte `offset` (`std::mem::offset_of!(EnvState, slot)`) in
    /// [`EnvState::words`] and in the GPU's SoA state.
    pub const fn word_index(offset: usize) -> usize {
        offset / 4
    }
}

impl BatchState {
    pub fn new(spec: &super::BatchSpec) -> BatchState {
        let n = spec.num_envs();
        let mut s = BatchState::zeroed(n);
        for i in 0..n {
            s.store(i, &EnvState::initial(&spec.scenario, &spec.params[i]));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The field list yields one word per field, in order, and the words round-trip.
    #[test]
    fn words_follow_the_field_list() {
        assert_eq!(EnvState::FIELDS.len(), STATE_WORDS);
        let s = EnvState {
            xm: 1.5,
            slot: 7,
            nonfinite: 3,
            ..EnvState::zeroed()
        };
        let w = s.words();
        assert_eq!(
            w[EnvState::word_index(std::mem::offset_of!(EnvState, xm))],
            1.5f32.to_bits()
        );
        assert_eq!(
            w[EnvState::word_index(std::mem::offset_of!(EnvState, slot))],
            7
        );
        assert_eq!(w[STATE_WORDS - 1], 3);
        assert_eq!(EnvState::from_words(w), s);
        for (k, (name, ty)) in EnvState::FIELDS.iter().enumerate() {
            use crate::record::WgslRecord;
            assert_eq!(EnvState::MEMBERS[k], (*name, 4 * k));
            assert!(*ty == "f32" || *ty == "u32", "{name}: {ty}");
        }
    }
}
