//! `tedi-weights`: training, the float sampler, evaluation and quantisation for TEDi, and the
//! data-preparation commands of `tedi-data` (`tedi_motion::prep`).

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;
use tedi_motion::dataset::Dataset;

#[derive(Parser)]
#[command(name = "tedi-weights", version, about = "TEDi data preparation and model tools")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Data preparation (also the `tedi-data` binary, which needs no training stack).
    #[command(flatten)]
    Data(tedi_motion::prep::DataCommand),
    /// Train (or resume) a TEDi model from a config and a dataset file.
    Train {
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        dataset: PathBuf,
        /// Output folder: checkpoint/, log.csv, ema.safetensors.
        #[arg(long)]
        out: PathBuf,
        /// Continue from out/checkpoint if present.
        #[arg(long)]
        resume: bool,
        /// Stop after this many steps in this run.
        #[arg(long)]
        max_steps: Option<usize>,
        /// Fine-tune: start from these weights (e.g. models/default/ema.safetensors) with a fresh
        /// optimizer; the config must describe the same network.
        #[arg(long)]
        init: Option<PathBuf>,
        /// The frozen teacher's weights when the config distils (`diffusion.distill`).
        #[arg(long)]
        teacher: Option<PathBuf>,
        /// cpu (burn's flex backend, the reference), cuda, cuda:N or wgpu (the GPU ones need a
        /// build with `--features cuda` or `--features wgpu`).
        #[arg(long, default_value = "cpu")]
        device: tedi_weights::train::TrainDevice,
    },
    /// The element-wise mean of weight files of one network (e.g. fine-tunes of one run with
    /// different seeds), written as a new safetensors file.
    Average {
        /// The config the weights were trained with (its model section is what counts).
        #[arg(long)]
        config: PathBuf,
        /// Weight files (safetensors), at least two.
        #[arg(long, value_delimiter = ',', required = true)]
        weights: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Feature channels (260 for the cmu-dance skeleton).
        #[arg(long, default_value_t = 260)]
        channels: usize,
    },
    /// Parameters and multiply-accumulates of a model config, or sizes of a quantised blob.
    Inspect {
        #[arg(long, required_unless_present = "blob")]
        config: Option<PathBuf>,
        /// A weight blob (`quantize` output): flash, arena, MACs per pass and per frame.
        #[arg(long, conflicts_with = "config")]
        blob: Option<PathBuf>,
        /// Feature channels (260 for the cmu-dance skeleton).
        #[arg(long, default_value_t = 260)]
        channels: usize,
    },
    /// Performance side by side: core vs burn per pass, MACs per frame for TEDi, the
    /// outpainting baseline and the paper's configuration, cost against window size.
    Bench {
        #[arg(long, default_value = "models/default")]
        model: PathBuf,
        #[arg(long, default_value = "models/default/model.tedi")]
        blob: PathBuf,
        #[arg(long, default_value_t = 40)]
        passes: usize,
    },
    /// Training speed: steps per second of `train` on a config and dataset (nothing is
    /// written) and where a step's time goes.
    BenchTrain {
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        dataset: PathBuf,
        /// Timed steps (after the untimed warm-up ones).
        #[arg(long, default_value_t = 50)]
        steps: usize,
        #[arg(long, default_value_t = 5)]
        warmup: usize,
        #[arg(long, default_value = "cpu")]
        device: tedi_weights::train::TrainDevice,
    },
    /// Training logs' loss curves in one PNG (colours in the order given: blue, red, green,
    /// purple, olive), to compare runs step by step.
    PlotLoss {
        /// A run's log.csv (several).
        #[arg(long, required = true)]
        log: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// The column to plot.
        #[arg(long, default_value = "loss")]
        column: String,
        /// Top of the y axis (default: twice the first log's median).
        #[arg(long)]
        y_max: Option<f64>,
    },
    /// A style switch on the integer stream: stream FROM, switch to TO at --switch-at with the
    /// core's blend, stream on; the style classifier's share of each before and after, per
    /// second after the switch, when it settled, and the lowest running-variance block.
    StyleSwitch(tedi_weights::style_switch::SwitchRequest),
    /// Quantise a model folder into the core's weight blob (int8 weights, i16 activations).
    Quantize {
        #[arg(long)]
        model: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Inference schedules to include (indices into the config's list; default all).
        #[arg(long, value_delimiter = ',')]
        schedules: Vec<usize>,
        /// Bundled primers to include (default all).
        #[arg(long, value_delimiter = ',')]
        primers: Vec<String>,
        /// Float streaming steps per primer and schedule used for calibration.
        #[arg(long, default_value_t = tedi_weights::quantize::QuantizeOptions::default().calibration_steps)]
        steps: usize,
        /// Headroom on every calibrated range (at least 1): wider ranges saturate less on
        /// buffers the calibration did not meet, at a coarser step.
        #[arg(long, default_value_t = tedi_weights::quantize::QuantizeOptions::default().margin)]
        margin: f64,
    },
    /// Package a training run as a model folder (weights, config, meta, primers, log, loss plot).
    ExportModel {
        #[arg(long)]
        run: PathBuf,
        #[arg(long)]
        dataset: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Number of validation clips to store as primers.
        #[arg(long, default_value_t = 4)]
        primers: usize,
        #[arg(long)]
        licence: String,
        /// The command line that trained the run (recorded in meta.json).
        #[arg(long)]
        provenance: String,
        /// The inference schedule `sample` uses by default (index into the config's list).
        #[arg(long, default_value_t = 0)]
        default_schedule: usize,
    },
    /// Stream motion from a model folder with the float sampler and write it as BVH.
    Sample {
        #[arg(long)]
        model: PathBuf,
        /// Frames to stream (1 to 1,080,000: ten hours).
        #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..=1_080_000))]
        frames: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Bundled primer name or a BVH file (default: the first bundled primer).
        #[arg(long)]
        primer: Option<String>,
        /// Inference schedule index into the config's `inference` list (default: the model's).
        #[arg(long)]
        schedule: Option<usize>,
        /// Guide clips, `file.bvh@FRAME` (several allowed).
        #[arg(long)]
        guide: Vec<String>,
        /// A root trajectory, `path.csv@FRAME`: one `x,z` line in metres per 30 fps frame.
        #[arg(long)]
        trajectory: Option<String>,
        #[arg(long)]
        out: PathBuf,
        /// Also write a filmstrip PNG.
        #[arg(long)]
        png: Option<PathBuf>,
        /// Keep the network's root path (no root locking to planted feet).
        #[arg(long)]
        no_root_lock: bool,
        /// Stream this style of the model's table (`any`: unconditioned, the default).
        #[arg(long)]
        style: Option<String>,
    },
    /// Quality metrics of a model against validation data: JSON, Markdown and PNG plots.
    Eval {
        #[arg(long)]
        model: PathBuf,
        #[arg(long)]
        dataset: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Frames of the main rollout (1,000 to 1,000,000: the lowest-block line needs two
        /// 500-frame blocks).
        #[arg(long, default_value_t = 5000, value_parser = clap::value_parser!(u64).range(1000..=1_000_000))]
        frames: u64,
        /// Rollouts of 400 frames for the diversity line (2 to 64: it is the spread between them).
        #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u64).range(2..=64))]
        rollouts: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Score seeds seed, seed+1, .. and report each metric's mean and range over them
        /// (the scorecard; 8 by default, single-seed figures move by +-15%; 1 to 64).
        #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..=64))]
        seeds: u64,
        /// Bundled primer name or a BVH path (default: the first bundled primer; with --style,
        /// the start of that style's first validation clip).
        #[arg(long)]
        primer: Option<String>,
        /// Stream this style (a model with a style input) and score it against the dataset's
        /// clips of that style alone; `any` streams unconditioned against every clip.
        #[arg(long)]
        style: Option<String>,
    },
    /// Every benchmark variant side by side (TEDi schedules, ramp-only ablation, quantised
    /// core, outpainting baseline) with the metrics of `eval`, seam jerk and latency plots.
    Compare(tedi_weights::compare::CompareRequest),
}

fn main() {
    tedi_motion::stdout::exit_quietly_when_stdout_closes();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Data(cmd) => tedi_motion::prep::run(cmd)?,
        Command::Train { config, dataset, out, resume, max_steps, init, teacher, device } => {
            // Refused before anything is written.
            device.device()?;
            let cfg = tedi_weights::config::Config::load(&config)?;
            tedi_weights::train::check_teacher(&cfg, teacher.as_deref())?;
            let ds = Dataset::load(&dataset)?;
            std::fs::create_dir_all(&out)?;
            let dest = out.join("config.json");
            // Copying a file onto itself truncates it: skip when the config already is the copy.
            let same = dest.canonicalize().ok().is_some_and(|d| config.canonicalize().ok() == Some(d));
            if !same {
                // The resolved config (an `extends` chain applied), so the run folder stands alone.
                std::fs::write(&dest, cfg.to_json()?).context("writing the run's config.json")?;
            }
            let opts = tedi_weights::train::TrainOptions {
                out,
                resume,
                max_steps_this_run: max_steps,
                init,
                teacher,
                device,
                ..Default::default()
            };
            tedi_weights::train::train(&cfg, &ds, &opts)?;
            println!("training done");
        }
        Command::Average { config, weights, out, channels } => {
            let cfg = tedi_weights::config::Config::load(&config)?;
            tedi_weights::train::average_weights(&cfg.model, channels, &weights, &out)?;
            println!("wrote {} (mean of {} files)", out.display(), weights.len());
        }
        Command::BenchTrain { config, dataset, steps, warmup, device } => {
            if steps == 0 {
                anyhow::bail!("--steps must be at least 1");
            }
            let cfg = tedi_weights::config::Config::load(&config)?;
            let ds = Dataset::load(&dataset)?;
            let b = tedi_weights::bench_train::run(&cfg, &ds, steps, warmup, device)?;
            print!("{}", tedi_weights::bench_train::report(&b, &tedi_weights::train::backend_name(device)));
        }
        Command::StyleSwitch(req) => {
            let r = tedi_weights::style_switch::style_switch(&req)?;
            println!("{}", r.line());
            if let Some(path) = &req.json {
                std::fs::write(path, serde_json::to_string_pretty(&r)?)
                    .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
            }
        }
        Command::PlotLoss { log, out, column, y_max } => {
            let mut curves = Vec::new();
            for path in &log {
                let text = tedi_motion::read_text_capped(path, 64 << 20)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                curves.push(
                    tedi_weights::plot::log_column(&text, &column, &path.display().to_string())
                        .map_err(anyhow::Error::msg)?,
                );
            }
            let y_max = y_max.unwrap_or_else(|| {
                let mut v = curves[0].clone();
                v.sort_by(f64::total_cmp);
                2.0 * v.get(v.len() / 2).copied().unwrap_or(1.0)
            });
            let png = tedi_weights::plot::loss_curves(&curves, y_max)
                .ok_or_else(|| anyhow::anyhow!("could not draw the plot"))?;
            std::fs::write(&out, png).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {} ({} curves of {column}, y from 0 to {y_max:.3})", out.display(), curves.len());
        }
        Command::Bench { model, blob, passes } => print!("{}", tedi_weights::bench::run(&model, &blob, passes)?),
        Command::Inspect { blob: Some(blob), .. } => {
            let bytes = std::fs::read(&blob).with_context(|| format!("reading {}", blob.display()))?;
            print!(
                "{}",
                tedi_weights::quant_report::describe_blob(&bytes).with_context(|| blob.display().to_string())?
            );
        }
        Command::Quantize { model, out, schedules, primers, steps, margin } => {
            let bundle = tedi_weights::bundle::Bundle::load(&model)?;
            let opts = tedi_weights::quantize::QuantizeOptions {
                schedules,
                primers,
                calibration_steps: steps,
                margin,
                ..Default::default()
            };
            let t0 = std::time::Instant::now();
            let q = tedi_weights::quantize::quantize(&bundle, &opts)?;
            std::fs::write(&out, &q.blob).with_context(|| format!("writing {}", out.display()))?;
            println!(
                "wrote {} ({} bytes; buffer Q{}; calibrated on {} float passes in {:.1} s)",
                out.display(),
                q.blob.len(),
                q.buffer_frac_bits,
                q.calibration_passes,
                t0.elapsed().as_secs_f64()
            );
            print!("{}", tedi_weights::quant_report::accuracy_report(&bundle, &q)?);
        }
        Command::Inspect { config, channels, .. } => {
            let config = config.context("--config or --blob is required")?;
            let cfg = tedi_weights::config::Config::load(&config)?;
            let device = burn::prelude::Device::flex();
            let model = tedi_weights::model::Tedi::new(&cfg.model, channels, &device);
            let report = tedi_weights::inspect::count(&model, &cfg, channels);
            print!("{report}");
        }
        Command::ExportModel { run, dataset, out, primers, licence, provenance, default_schedule } => {
            let req = tedi_weights::export::ExportRequest {
                primers,
                licence: &licence,
                provenance: &provenance,
                default_schedule,
            };
            tedi_weights::export::export_model(&run, &dataset, &out, &req)?;
        }
        Command::Sample { model, frames, seed, primer, schedule, guide, trajectory, out, png, no_root_lock, style } => {
            let req = tedi_weights::report::SampleRequest {
                frames: frames as usize,
                seed,
                primer,
                schedule,
                guides: guide,
                trajectory,
                root_lock: !no_root_lock,
                style,
            };
            tedi_weights::report::sample(&model, &req, &out, png.as_deref())?;
        }
        Command::Eval { model, dataset, out, frames, rollouts, seed, seeds, primer, style } => {
            let (p, st) = (primer.as_deref(), style.as_deref());
            let (frames, rollouts, seeds) = (frames as usize, rollouts as usize, seeds as usize);
            tedi_weights::report::eval(&model, &dataset, &out, frames, rollouts, seed, seeds, p, st)?;
        }
        Command::Compare(req) => {
            tedi_weights::compare::compare(&req)?;
        }
    }
    Ok(())
}
