//! One tap runner per network: load the weights as tog's pipeline does, run
//! on the reference's inputs, return the taps in the order they are computed.

use tog_nn::taps::Taps;

use super::{Context, ParityModel};

mod clip;
mod dino;
mod maskrcnn;
mod resnet;
mod s2anet;
mod sam;

/// Runs `model` on the reference's inputs.
pub fn taps(model: ParityModel, ctx: &Context) -> anyhow::Result<Taps> {
    match model {
        ParityModel::Sam => sam::taps(ctx),
        ParityModel::Clip => clip::taps(ctx),
        ParityModel::Dino => dino::taps(ctx),
        ParityModel::Resnet => resnet::taps(ctx),
        ParityModel::Maskrcnn => maskrcnn::taps(ctx),
        ParityModel::S2anet => s2anet::taps(ctx),
    }
}
