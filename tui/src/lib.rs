//! The terminal dashboard of the Anthrob system: a pure [`model::Model`] built from the
//! messages the system publishes, drawn by pure functions ([`view::render`]); the binary
//! `anthrob-tui` is the thin shell that subscribes over iceoryx2, reads keys and draws.
//!
//! The dashboard only subscribes (and sends the supervisor the commands a person types): the
//! system's publishers use safe overflow, so a slow or stopped dashboard loses its oldest
//! samples and never holds a publisher up.

pub mod model;
pub mod view;

pub use model::{Action, Model, Msg, MuscleInfo, Tab};
pub use view::render;

#[cfg(test)]
mod tests;
