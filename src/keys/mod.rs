//! Keys, in one place: one key with modifiers as the config names it ([`KeyBinding`],
//! parsed when the config is read) and the key table the terminal dispatches on and its
//! help lists ([`Keymap`]), so what the help says is what the keys do.

mod binding;
mod table;

pub use binding::*;
pub use table::*;
