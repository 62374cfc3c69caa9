//! Records shared by Rust and WGSL: `#[repr(C)]` Pod structs that the host uploads or downloads
//! whole and the shaders read or write whole, as a WGSL struct of the same name, members and
//! offsets (`array<StepOut>` and the like; the wgpu boids example's `array<Particle>`).
//! [`wgsl_record!`](crate::wgsl_record) declares one and records its members, so that `tests/wgsl_records.rs` can
//! compare every record, member by member, with the struct naga compiles from `shaders/*.wgsl`.

/// A struct laid out as the WGSL struct called [`WgslRecord::NAME`].
pub trait WgslRecord: bytemuck::Pod {
    /// The WGSL struct's name.
    const NAME: &'static str;
    /// (member, byte offset), in declaration order.
    const MEMBERS: &'static [(&'static str, usize)];
}

/// Declares a `#[repr(C)]` struct (attributes, derives and docs as given) and implements
/// [`WgslRecord`] for it from the same member list.
#[macro_export]
macro_rules! wgsl_record {
    (
        $(#[$m:meta])*
        pub struct $name:ident { $($(#[$fm:meta])* pub $f:ident : $t:ty),* $(,)? }
    ) => {
        $(#[$m])*
        #[repr(C)]
        pub struct $name { $($(#[$fm])* pub $f: $t,)* }

        impl $crate::record::WgslRecord for $name {
            const NAME: &'static str = stringify!($name);
            const MEMBERS: &'static [(&'static str, usize)] =
                &[$((stringify!($f), std::mem::offset_of!($name, $f)),)*];
        }
    };
}
