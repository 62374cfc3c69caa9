//! Enums named by strings in one table: the CLI parses them (`clap::ValueEnum`, with the names
//! in `--help`), configs name them, and errors list the names. One `named_enum!` per choice
//! replaces hand-written `FromStr`/`name` pairs that had to be kept in step.

/// `named_enum! { /// doc \n pub enum T { A = "a", B = "b" } }` defines `T` with `T::ALL`,
/// `T::NAMES`, `name()`, `parse()`, `FromStr` (an error listing the names) and `clap::ValueEnum`.
#[macro_export]
macro_rules! named_enum {
    (
        $(#[$meta:meta])*
        pub enum $T:ident : $what:literal { $( $(#[$vmeta:meta])* $V:ident = $name:literal ),+ $(,)? }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum $T { $( $(#[$vmeta])* $V ),+ }

        impl $T {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$T] = &[$($T::$V),+];
            /// The names configs and the command line use, in declaration order.
            pub const NAMES: &'static [&'static str] = &[$($name),+];

            /// This variant's name.
            pub fn name(self) -> &'static str {
                match self { $($T::$V => $name),+ }
            }

            /// The variant a name stands for.
            pub fn parse(s: &str) -> Option<$T> {
                match s { $($name => Some($T::$V),)+ _ => None }
            }
        }

        impl std::str::FromStr for $T {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                $T::parse(s).ok_or_else(|| {
                    format!("unknown {} {s:?} (expected one of {})", $what, $T::NAMES.join(", "))
                })
            }
        }

        impl std::fmt::Display for $T {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl clap::ValueEnum for $T {
            fn value_variants<'a>() -> &'a [Self] {
                Self::ALL
            }
            fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
                Some(clap::builder::PossibleValue::new(self.name()))
            }
        }
    };
}

#[cfg(test)]
mod tests {
    named_enum! {
        /// A test choice.
        pub enum Fruit: "fruit" { Apple = "apple", BloodOrange = "blood-orange" }
    }

    #[test]
    fn names_parse_both_ways_and_errors_list_them() {
        for f in Fruit::ALL {
            assert_eq!(Fruit::parse(f.name()), Some(*f));
            assert_eq!(f.to_string(), f.name());
        }
        assert_eq!("blood-orange".parse::<Fruit>(), Ok(Fruit::BloodOrange));
        let e = "pear".parse::<Fruit>().unwrap_err();
        assert_eq!(
            e,
            "unknown fruit \"pear\" (expected one of apple, blood-orange)"
        );
        use clap::ValueEnum;
        assert_eq!(Fruit::from_str("apple", false), Ok(Fruit::Apple));
    }
}
