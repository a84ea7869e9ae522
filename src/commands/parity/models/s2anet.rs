//! `tog parity s2anet`.

use tog_nn::taps::Taps;

use crate::commands::parity::Context;

/// tog's taps of s2anet on the reference's inputs.
pub fn taps(_ctx: &Context) -> anyhow::Result<Taps> {
    anyhow::bail!("tog parity s2anet: not built yet")
}
