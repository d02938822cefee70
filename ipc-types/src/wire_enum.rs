//! Enums that cross the wire as a `u32`: one declaration gives the `#[repr(u32)]` enum, its
//! `TryFrom<u32>` (an unknown number is an error, never a guess) and its name for people.

/// A number that is not a value of the enum it was read as (a peer of another build).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} value {value} (is the peer a build of another version?)")]
pub struct UnknownValue {
    /// The enum.
    pub what: &'static str,
    /// The number received.
    pub value: u32,
}

/// Declares a wire enum: `Variant = number => "name"`.
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident {
            $( $(#[$vmeta:meta])* $var:ident = $val:literal => $text:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        #[repr(u32)]
        pub enum $name {
            $( $(#[$vmeta])* $var = $val ),+
        }

        impl TryFrom<u32> for $name {
            type Error = $crate::UnknownValue;
            fn try_from(v: u32) -> Result<Self, Self::Error> {
                match v {
                    $( $val => Ok(Self::$var), )+
                    _ => Err($crate::UnknownValue { what: stringify!($name), value: v }),
                }
            }
        }

        impl $name {
            /// The name shown to people.
            pub fn name(self) -> &'static str {
                match self {
                    $( Self::$var => $text ),+
                }
            }

            /// The name of a number off the wire, or what is wrong with it.
            pub fn name_of(v: u32) -> std::borrow::Cow<'static, str> {
                match Self::try_from(v) {
                    Ok(x) => x.name().into(),
                    Err(e) => e.to_string().into(),
                }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}
