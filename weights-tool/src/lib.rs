//! Library side of `tedi-weights`: config, diffusion schedule, the burn model, losses, training.

pub mod bench;
pub mod bench_train;
pub mod bundle;
pub mod compare;
pub mod config;
pub mod diffusion;
pub mod distill;
pub mod eval;
pub mod export;
pub mod fused_loss;
pub mod inspect;
pub mod losses;
pub mod mirror;
pub mod model;
pub mod outpaint;
pub mod plot;
pub mod quant_report;
pub mod quantize;
pub mod report;
pub mod sampler;
pub mod step;
pub mod style_fidelity;
pub mod train;
pub mod windows;
