//! The one config file of a model: network shape, diffusion schedule, inference schedules,
//! losses and training settings (JSON).

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub model: ModelConfig,
    pub diffusion: DiffusionConfig,
    /// Buffer layouts used at inference; the ramp branch of training draws from these.
    pub inference: Vec<InferenceSchedule>,
    pub loss: LossConfig,
    pub train: TrainConfig,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Frames in the network's window (= the motion buffer).
    pub window: usize,
    /// Channel width at each resolution; level l works on window / 2^l frames.
    pub widths: Vec<usize>,
    /// Residual blocks per level on the way down (the way up has the same count).
    pub blocks: usize,
    /// Residual blocks at the lowest resolution.
    pub mid_blocks: usize,
    pub groups: usize,
    /// Sinusoidal noise-level features, and the width of the embedding MLP.
    pub level_features: usize,
    pub embed_width: usize,
    /// Kernel sizes of the input and output projections (1 or 3).
    pub in_kernel: usize,
    pub out_kernel: usize,
    /// Dropout probability inside every residual block during training (before its second
    /// conv, as in DDPM); inference never drops. 0 (the default) is no dropout.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub dropout: f64,
    /// Rows of the style table: "any" (row 0, unconditioned) and the dataset's styles in its
    /// order; 0 (the default) is a network without a style input. A style's row is added to
    /// the level embedding after its MLP, so each block sees it as a FiLM offset.
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub styles: usize,
}

impl ModelConfig {
    /// A network small enough to train in seconds (window 16, widths 16/32): the tests' model.
    pub fn tiny() -> ModelConfig {
        ModelConfig {
            window: 16,
            widths: vec![16, 32],
            blocks: 1,
            mid_blocks: 1,
            groups: 4,
            level_features: 8,
            embed_width: 16,
            in_kernel: 1,
            out_kernel: 3,
            dropout: 0.0,
            styles: 0,
        }
    }
}

/// Frames over which the slide loss averages the velocity error unless a config says otherwise.
pub const DEFAULT_SLIDE_FRAMES: usize = 8;

fn default_slide_frames() -> usize {
    DEFAULT_SLIDE_FRAMES
}

fn is_default_slide_frames(v: &usize) -> bool {
    *v == DEFAULT_SLIDE_FRAMES
}

fn default_style_any() -> f64 {
    0.2
}

fn is_default_style_any(v: &f64) -> bool {
    *v == default_style_any()
}

fn one() -> f64 {
    1.0
}

fn is_one(v: &f64) -> bool {
    *v == 1.0
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiffusionConfig {
    /// Trained noise levels 1..=levels (level 0 is clean).
    pub levels: usize,
    /// Cosine schedule offset s (Nichol & Dhariwal 2021).
    pub cosine_s: f64,
    /// Probability of the i.i.d. random level vector (else a ramp from `inference`).
    pub p_random: f64,
    /// `per_frame` (TEDi) or `window`: one level for the whole window, the ordinary
    /// diffusion model that the outpainting baseline of the benchmarks uses.
    #[serde(default)]
    pub levels_per: LevelsPer,
    /// Input perturbation gamma (Ning et al. 2023, "Input Perturbation Reduces Exposure Bias
    /// in Diffusion Models"): a training input at level t is `sqrt(ab) x0 + sqrt(1 - ab)
    /// (e + gamma xi)` with the target still x0, so the network learns to pull back inputs
    /// that are a little off their level, as its own earlier predictions in the streaming
    /// buffer are. 0 (the default) is plain DDPM training.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub input_perturbation: f64,
    /// Diffusion rectification (Zhou et al. 2024, "DREAM"): before each step a gradient-free
    /// pass predicts x0 from the batch, and every input moves by `lambda sqrt(ab) (x0_hat -
    /// x0)` with `lambda = (1 - ab)^(p / 2)`, the target still x0. So the network trains on
    /// inputs that carry its own errors, as the streaming buffer's frames do (built from its
    /// earlier predictions), and learns to correct them. `p` is this field: 1 is the paper's
    /// lambda, 0 moves the input fully; absent (the default) is plain DDPM training.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dream_power: Option<f64>,
    /// The blocks of the inference schedules whose ramps training draws (a schedule-specific
    /// fine-tune: `[4]` trains on the B = 4 ramp alone); absent (the default): every schedule's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ramp_blocks: Option<Vec<usize>>,
    /// Progressive distillation onto a coarser schedule (`distill.rs`): a share of the
    /// windows trains the network to take in one pass what the teacher (`train --teacher`)
    /// takes in `block / teacher_block` passes; absent (the default): none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distill: Option<DistillConfig>,
}

/// See [`DiffusionConfig::distill`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DistillConfig {
    /// The student's block: the inference schedule (with history) it is distilled for.
    pub block: usize,
    /// The teacher's block (1: the finest schedule), a divisor of `block`.
    #[serde(default = "one_usize")]
    pub teacher_block: usize,
    /// Probability that a training window is a distilled one (the rest train as usual).
    pub share: f64,
}

impl DistillConfig {
    /// The student's and the teacher's schedules of a distillation config, checked against each
    /// other: same history and window, the teacher's block a divisor of the student's.
    pub fn layouts(&self, config: &Config) -> Result<(InferenceSchedule, InferenceSchedule, usize)> {
        let d = self;
        let pick = |block: usize, what: &str| -> Result<InferenceSchedule> {
            let found: Vec<&InferenceSchedule> =
                config.inference.iter().filter(|s| s.block == block && s.history > 0).collect();
            match found.first() {
                Some(s) if found.iter().all(|o| o.same_layout(s)) => Ok(**s),
                Some(_) => {
                    bail!("diffusion.distill.{what} {block}: the inference schedules have several layouts with that block")
                }
                None => bail!("diffusion.distill.{what} {block}: no inference schedule with history has that block"),
            }
        };
        let student = pick(d.block, "block")?;
        let teacher = pick(d.teacher_block, "teacher_block")?;
        if teacher.history != student.history || teacher.frames() != student.frames() {
            bail!(
                "diffusion.distill: the teacher's schedule {teacher:?} and the student's {student:?} differ in history or window"
            );
        }
        if d.teacher_block == 0 || d.block <= d.teacher_block || d.block % d.teacher_block != 0 {
            bail!(
                "diffusion.distill.block {} must be a multiple of teacher_block {} and larger",
                d.block,
                d.teacher_block
            );
        }
        Ok((student, teacher, d.block / d.teacher_block))
    }
}

fn one_usize() -> usize {
    1
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LevelsPer {
    #[default]
    PerFrame,
    Window,
}

/// A motion buffer: `history` clean frames (level 0) followed by `slots` noisy blocks of
/// `block` frames each; block j (1-based) sits at level round(j * levels / slots).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InferenceSchedule {
    pub history: usize,
    pub slots: usize,
    pub block: usize,
    /// DDIM's eta for the posterior step of the slots at levels `1..=eta_levels` (every level
    /// when `eta_levels` is 0): 1 is DDPM (the paper's sampler), 0 deterministic, above 1 more
    /// fresh noise and less of the frame's own noisy value, up to the step that keeps none of
    /// it (the clean prediction noised afresh to the lower level), where eta is capped
    /// (`Schedule::posterior_eta` in `diffusion.rs`). Sampling only; training is the same
    /// for every eta.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub eta: f64,
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub eta_levels: usize,
    /// The sampler's temperature: the fresh noise of the steps from levels above
    /// `noise_scale_above` multiplied by this (1, the default: each level's own variance;
    /// above 1 the noisy end of the buffer is noisier than its level, which livens the
    /// stream). Sampling only.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub noise_scale: f64,
    #[serde(default, skip_serializing_if = "is_zero_usize")]
    pub noise_scale_above: usize,
    /// Levels staggered within a block: the buffer's frames take the levels of the B = 1 ramp
    /// of the same window (frame i of the noisy part at round((i + 1) levels / (slots block)))
    /// instead of one level per block, and each pass still moves every frame a block's worth
    /// of frames forward, so a frame steps the same number of levels but never shares its
    /// level with its neighbours. false (the default): one level per block.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub stagger: bool,
}

/// The largest eta a schedule may ask for (every step of the shipped layouts is capped well
/// below it).
pub const MAX_ETA: f64 = 4.0;
/// The largest sampler temperature a schedule may ask for.
pub const MAX_NOISE_SCALE: f64 = 2.0;

fn is_zero_usize(v: &usize) -> bool {
    *v == 0
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    pub diff: f64,
    pub pos: f64,
    pub contact: f64,
    /// Weight of the contact-point velocity term: the heading-frame velocity of each contact
    /// point from the predicted rotations and root against the data's (unlike L_contact it
    /// has no pull towards standing still). 0 (the default) leaves it out.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub vel: f64,
    /// Weight of the slide term: the same velocity error, horizontal only, averaged over
    /// `slide_frames` consecutive frames before squaring, so a steady drift of a planted foot
    /// counts in full while frame-to-frame jitter averages out. 0 (the default) leaves it out.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub slide: f64,
    /// Frames the slide term averages over (default 8).
    #[serde(default = "default_slide_frames", skip_serializing_if = "is_default_slide_frames")]
    pub slide_frames: usize,
    /// Which contact labels weight the foot velocities in L_contact (eq. 5).
    #[serde(default)]
    pub contact_labels: ContactLabels,
    /// How each frame's noise level weights its L_contact term.
    #[serde(default)]
    pub contact_levels: ContactLevels,
    /// How L_diff and L_pos score an error.
    #[serde(default, skip_serializing_if = "ErrorNorm::is_l2")]
    pub norm: ErrorNorm,
    /// How L_vel and L_slide score an error.
    #[serde(default, skip_serializing_if = "ErrorNorm::is_l2")]
    pub vel_norm: ErrorNorm,
    /// How many times the four root channels (heading change, x/z displacement, height) count in
    /// L_diff's mean over channels (1, the default, counts them like the other 256). They carry
    /// the whole trajectory, and an error in the displacement slides every planted foot.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub root_weight: f64,
    /// How many times the contact-label channels count in L_diff's mean over channels (1, the
    /// default, counts them like the others). Eq. 5 weights a foot's velocity by its predicted
    /// label, so a network can lower L_contact by labelling a moving foot free; L_diff, where the
    /// labels are 4 channels of 260, is all that pulls them back to the data's.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub label_weight: f64,
    /// Min-SNR-gamma level weighting (Hang et al. 2023, "Efficient Diffusion Training via
    /// Min-SNR Weighting Strategy"): every frame's L_diff, L_pos, L_vel and L_contact terms are
    /// weighted by `min(SNR, gamma)` of its level (for x0 prediction), divided by that weight's
    /// mean over levels 0..=T so the loss keeps about its scale. The noisiest levels, whose x0 cannot
    /// be known and whose errors dominate a uniform mean, then count less than the nearly clean
    /// ones that decide the emitted frame's detail (a planted foot). 0 (the default) weights
    /// every level alike. Not combined with `slide`.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub min_snr: f64,
}

/// `l2` (the default model was trained so) squares each error, so the network predicts the
/// mean of what the noisy input allows. `l1` takes its absolute value, so it predicts the
/// median: where a foot is planted in most of the plausible continuations its velocity is
/// predicted as zero instead of as a fraction of the moving foot's speed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ErrorNorm {
    #[default]
    L2,
    L1,
}

impl ErrorNorm {
    fn is_l2(&self) -> bool {
        *self == ErrorNorm::L2
    }
}

/// `uniform` (the default model was trained so) weights every frame alike. `alpha-bar`
/// weights a frame by alpha-bar of its level: feet are planted where the input still shows
/// whether they are, instead of damping every foot in the blurred plan the network makes at
/// high noise levels (seen with `uniform`, weight 1.0: skating 2.4x -> 1.6x the data's, but
/// the lowest 500-frame running variance 0.63 -> 0.17 of the data's).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContactLevels {
    #[default]
    Uniform,
    AlphaBar,
}

/// `predicted` (the default model was trained so) can be gamed: a model lowers L_contact by
/// predicting no contact at all (seen with weight 1.0: contact fraction fell to ~0). `target`
/// uses the data's labels, as the paper's "true contact labels".
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ContactLabels {
    #[default]
    Predicted,
    Target,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub batch: usize,
    pub steps: usize,
    pub lr: f64,
    pub warmup: usize,
    pub weight_decay: f64,
    pub grad_clip: f64,
    pub ema: f64,
    pub seed: u64,
    /// Left/right mirroring as augmentation (probability 1/2 per window).
    pub mirror: bool,
    /// Windows drawn with probability proportional to their motion (mean joint speed plus
    /// root speed) to this power; 0 (the default) draws every window equally often.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub motion_power: f64,
    /// With a style input: the share of training windows given the "any" style instead of
    /// their clip's, so unconditioned sampling still works.
    #[serde(default = "default_style_any", skip_serializing_if = "is_default_style_any")]
    pub style_any: f64,
    pub checkpoint_every: usize,
    pub log_every: usize,
}

impl InferenceSchedule {
    /// A DDPM schedule (eta 1 at every level).
    pub const fn new(history: usize, slots: usize, block: usize) -> InferenceSchedule {
        InferenceSchedule {
            history,
            slots,
            block,
            eta: 1.0,
            eta_levels: 0,
            noise_scale: 1.0,
            noise_scale_above: 0,
            stagger: false,
        }
    }

    /// The eta of the posterior step from `level`.
    pub fn eta_at(&self, level: usize) -> f64 {
        if self.eta_levels == 0 || level <= self.eta_levels {
            self.eta
        } else {
            1.0
        }
    }

    /// The schedule in reports and tables, e.g. "H=8 56x1" or "H=8 56x1 eta 0.7 at levels 1-16".
    pub fn label(&self) -> String {
        format!("H={} {}x{}{}", self.history, self.slots, self.block, self.sampler_label())
    }

    /// The factor on the fresh noise of the step from `level`.
    pub fn noise_scale_at(&self, level: usize) -> f64 {
        if level > self.noise_scale_above {
            self.noise_scale
        } else {
            1.0
        }
    }

    /// How the schedule's sampler differs from DDPM with one level per block, for labels: empty
    /// for that, else e.g. " eta 0.7 at levels 1-16", " staggered eta 2 noise x1.3 above level 48".
    pub fn sampler_label(&self) -> String {
        let eta = match (self.eta == 1.0, self.eta_levels) {
            (true, _) => String::new(),
            (false, 0) => format!(" eta {}", self.eta),
            (false, l) => format!(" eta {} at levels 1-{l}", self.eta),
        };
        let noise = match (self.noise_scale == 1.0, self.noise_scale_above) {
            (true, _) => String::new(),
            (false, 0) => format!(" noise x{}", self.noise_scale),
            (false, l) => format!(" noise x{} above level {l}", self.noise_scale),
        };
        let stagger = if self.stagger { " staggered" } else { "" };
        stagger.to_string() + &eta + &noise
    }

    /// The sampler fields in range: eta in [0, `MAX_ETA`], `eta_levels` in `0..=levels`,
    /// `noise_scale` in (0, `MAX_NOISE_SCALE`], `noise_scale_above` below `levels`.
    pub fn check_sampler(&self, levels: usize) -> Result<()> {
        if !(0.0..=MAX_ETA).contains(&self.eta) || self.eta_levels > levels {
            bail!("inference schedule {self:?}: eta must be in [0, {MAX_ETA}] and eta_levels in 0..={levels} (0: every level)");
        }
        if !(self.noise_scale > 0.0 && self.noise_scale <= MAX_NOISE_SCALE) || self.noise_scale_above >= levels {
            bail!("inference schedule {self:?}: noise_scale must be in (0, {MAX_NOISE_SCALE}] and noise_scale_above in 0..{levels} (0: every level)");
        }
        Ok(())
    }

    /// Same buffer layout (and so the same levels), whatever the sampler's eta and noise.
    pub fn same_layout(&self, other: &InferenceSchedule) -> bool {
        (self.history, self.slots, self.block, self.stagger) == (other.history, other.slots, other.block, other.stagger)
    }

    pub fn frames(&self) -> usize {
        self.history + self.slots * self.block
    }

    /// Level of each of the `frames()` buffer positions.
    pub fn levels(&self, levels: usize) -> Vec<usize> {
        // Staggered, the frames take the levels of the B = 1 ramp of the same window.
        let (slots, block) = if self.stagger { (self.slots * self.block, 1) } else { (self.slots, self.block) };
        let mut out = vec![0; self.history];
        for j in 1..=slots {
            let l = ((j * levels) as f64 / slots as f64).round() as usize;
            out.extend(std::iter::repeat_n(l.clamp(1, levels), block));
        }
        out
    }
}

impl Config {
    /// Reads a config file. A file may start from another with `"extends": "other.json"` (a path
    /// relative to the file) and give only what differs: its other fields are a JSON merge
    /// patch (RFC 7386) over the base's, objects merged key by key, anything else (arrays
    /// included) replacing the base's value, `null` removing it. The result is validated whole.
    pub fn load(path: &Path) -> Result<Config> {
        let value = resolve(path, 0)?;
        let c: Config = serde_json::from_value(value).with_context(|| format!("parsing config {}", path.display()))?;
        c.validate().with_context(|| format!("config {}", path.display()))?;
        Ok(c)
    }

    /// The config as one complete JSON document (what a run folder keeps, `extends` resolved).
    pub fn to_json(&self) -> Result<String> {
        Ok(serde_json::to_string_pretty(self)? + "\n")
    }

    pub fn validate(&self) -> Result<()> {
        let m = &self.model;
        if m.widths.is_empty() {
            bail!("model.widths is empty");
        }
        let factor = 1usize << (m.widths.len() - 1);
        if m.window == 0 || m.window % factor != 0 {
            bail!("model.window {} must be a positive multiple of 2^(levels-1) = {factor}", m.window);
        }
        for w in &m.widths {
            if *w == 0 || w % m.groups != 0 {
                bail!("width {w} is not a positive multiple of groups {}", m.groups);
            }
        }
        if !matches!(m.in_kernel, 1 | 3) || !matches!(m.out_kernel, 1 | 3) {
            bail!("in_kernel and out_kernel must be 1 or 3");
        }
        if !(0.0..1.0).contains(&m.dropout) {
            bail!("model.dropout must be in [0, 1), got {}", m.dropout);
        }
        if m.styles == 1 || m.styles > 16 {
            bail!("model.styles must be 0 (no style input) or 2-16 (\"any\" and 1-15 styles), got {}", m.styles);
        }
        if !(0.0..=1.0).contains(&self.train.style_any) {
            bail!("train.style_any must be in [0, 1], got {}", self.train.style_any);
        }
        if m.level_features % 2 != 0 || m.level_features == 0 {
            bail!("level_features must be even and positive");
        }
        if self.diffusion.levels == 0 || !(0.0..=1.0).contains(&self.diffusion.p_random) {
            bail!("diffusion.levels must be positive and p_random in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.diffusion.input_perturbation) {
            bail!("diffusion.input_perturbation must be in [0, 1], got {}", self.diffusion.input_perturbation);
        }
        if let Some(p) = self.diffusion.dream_power {
            if !(0.0..=4.0).contains(&p) {
                bail!("diffusion.dream_power must be in [0, 4] (1 is DREAM's lambda), got {p}");
            }
        }
        if let Some(d) = &self.diffusion.distill {
            if !(0.0..=1.0).contains(&d.share) {
                bail!("diffusion.distill.share must be in [0, 1], got {}", d.share);
            }
            d.layouts(self)?;
        }
        let l = &self.loss;
        // Checked only where the term is used, so short-window configs need not set it.
        if l.slide > 0.0 && (l.slide_frames == 0 || l.slide_frames >= m.window) {
            bail!(
                "loss.slide_frames must be between 1 and model.window - 1 = {}, got {}",
                m.window - 1,
                l.slide_frames
            );
        }
        if !(l.min_snr.is_finite() && l.min_snr >= 0.0) {
            bail!("loss.min_snr must be 0 (off) or a positive gamma, got {}", l.min_snr);
        }
        if l.min_snr > 0.0 && l.slide > 0.0 {
            bail!("loss.min_snr does not weight loss.slide; set one of them to 0");
        }
        if !(l.root_weight.is_finite() && l.root_weight > 0.0) {
            bail!("loss.root_weight must be a positive number, got {}", l.root_weight);
        }
        if !(l.label_weight.is_finite() && l.label_weight > 0.0) {
            bail!("loss.label_weight must be a positive number, got {}", l.label_weight);
        }
        if self.inference.is_empty() {
            bail!("at least one inference schedule is needed");
        }
        for s in &self.inference {
            if s.frames() != m.window || s.slots == 0 || s.block == 0 || s.slots > self.diffusion.levels {
                bail!(
                    "inference schedule {s:?} must fill the window ({} frames) with 1..={} slots",
                    m.window,
                    self.diffusion.levels
                );
            }
            s.check_sampler(self.diffusion.levels)?;
        }
        if let Some(blocks) = &self.diffusion.ramp_blocks {
            if let Some(b) = blocks.iter().find(|&&b| !self.inference.iter().any(|s| s.block == b)) {
                bail!(
                    "diffusion.ramp_blocks: no inference schedule has block {b} (the schedules: {:?})",
                    self.inference
                );
            }
            if blocks.is_empty() {
                bail!("diffusion.ramp_blocks: empty; leave it out to draw every schedule's ramp");
            }
        }
        if !(0.0..=4.0).contains(&self.train.motion_power) {
            bail!("train.motion_power must be in [0, 4], got {}", self.train.motion_power);
        }
        if self.train.batch == 0 || self.train.steps == 0 {
            bail!("train.batch and train.steps must be positive");
        }
        if self.train.checkpoint_every == 0 || self.train.log_every == 0 {
            bail!("train.checkpoint_every and train.log_every must be positive (steps between writes)");
        }
        Ok(())
    }
}

/// Longest chain of `extends` followed: deeper is taken to be a cycle.
const MAX_EXTENDS: usize = 8;

/// The JSON of a config file with its `extends` chain applied.
fn resolve(path: &Path, depth: usize) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading config {}", path.display()))?;
    let mut value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing config {}", path.display()))?;
    let Some(object) = value.as_object_mut() else {
        bail!("config {}: the file must hold a JSON object", path.display());
    };
    let Some(base) = object.remove("extends") else {
        return Ok(value);
    };
    let Some(base) = base.as_str() else {
        bail!("config {}: \"extends\" must be a file name (a string), got {base}", path.display());
    };
    if depth >= MAX_EXTENDS {
        bail!("config {}: more than {MAX_EXTENDS} levels of \"extends\" (a cycle?)", path.display());
    }
    let base_path = path.parent().unwrap_or(Path::new(".")).join(base);
    let mut merged =
        resolve(&base_path, depth + 1).with_context(|| format!("config {} extends {base}", path.display()))?;
    merge_patch(&mut merged, value);
    Ok(merged)
}

/// RFC 7386 JSON merge patch.
fn merge_patch(target: &mut serde_json::Value, patch: serde_json::Value) {
    let serde_json::Value::Object(patch) = patch else {
        *target = patch;
        return;
    };
    if !target.is_object() {
        *target = serde_json::Value::Object(serde_json::Map::new());
    }
    if let serde_json::Value::Object(fields) = target {
        for (key, value) in patch {
            if value.is_null() {
                fields.remove(&key);
            } else {
                merge_patch(fields.entry(key).or_insert(serde_json::Value::Null), value);
            }
        }
    }
}

#[cfg(test)]
#[path = "config_tests.rs"]
mod tests;
