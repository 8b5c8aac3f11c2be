//! Library side of `tedi-weights`, in folders by job; the module paths stay flat
//! (`tedi_weights::train`, `tedi_weights::sampler`, ...).
//!
//! - `config.rs`: the one config file of a model, at the bottom (it imports nothing of the crate).
//! - `training/`: the burn network, the diffusion schedule, the losses (tensor and fused), the
//!   training step and loop, distillation, training windows, the training benchmark.
//! - `evaluation/`: model folders, the float sampler, outpainting, the scorecard and its
//!   reports, style fidelity, `export-model`, plots.
//! - `quantisation/`: the f64 mirror of the integer network, the quantiser, its accuracy
//!   reports, blob inspection, the inference benchmark.

pub mod config;

#[path = "training/bench_train.rs"]
pub mod bench_train;
#[path = "training/diffusion.rs"]
pub mod diffusion;
#[path = "training/distill.rs"]
pub mod distill;
#[path = "training/fused_loss.rs"]
pub mod fused_loss;
#[path = "training/losses.rs"]
pub mod losses;
#[path = "training/model.rs"]
pub mod model;
#[path = "training/step.rs"]
pub mod step;
#[path = "training/train.rs"]
pub mod train;
#[path = "training/windows.rs"]
pub mod windows;

#[path = "evaluation/bundle.rs"]
pub mod bundle;
#[path = "evaluation/compare.rs"]
pub mod compare;
#[path = "evaluation/eval.rs"]
pub mod eval;
#[path = "evaluation/export.rs"]
pub mod export;
#[path = "evaluation/outpaint.rs"]
pub mod outpaint;
#[path = "evaluation/plot.rs"]
pub mod plot;
#[path = "evaluation/report.rs"]
pub mod report;
#[path = "evaluation/sampler.rs"]
pub mod sampler;
#[path = "evaluation/style_fidelity.rs"]
pub mod style_fidelity;
#[path = "evaluation/style_switch.rs"]
pub mod style_switch;

#[path = "quantisation/bench.rs"]
pub mod bench;
#[path = "quantisation/inspect.rs"]
pub mod inspect;
#[path = "quantisation/mirror.rs"]
pub mod mirror;
#[path = "quantisation/quant_report.rs"]
pub mod quant_report;
#[path = "quantisation/quantize.rs"]
pub mod quantize;
#[path = "quantisation/quantize_styles.rs"]
pub mod quantize_styles;
