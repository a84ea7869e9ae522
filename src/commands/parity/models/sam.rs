//! `tog parity sam`.

use tog_nn::taps::Taps;

use crate::commands::parity::Context;

/// tog's taps of sam on the reference's inputs.
pub fn taps(_ctx: &Context) -> anyhow::Result<Taps> {
    anyhow::bail!("tog parity sam: not built yet")
}
