//! A style switch on the integer stream (`tedi-weights style-switch`): the quantised blob
//! streams style A, switches to B with the core's blend (`Streamer::set_style`), and streams B
//! on for minutes. The classifier of [`crate::style_fidelity`] labels every 32-frame window
//! (stride 8); the report gives the share of A before, of B after, B's share per second after
//! the switch, when the switch settled, and whether the long stream collapsed (its lowest
//! 500-frame block of running variance against the data's).
//!
//! Settled: the first second `d` after the switch at which B's share of the windows of the next
//! 4 s is at least 80% of its share from 10 s after the switch to the end (its steady state).

use crate::bundle::Bundle;
use crate::eval::{running_variance, Decoded, Reference};
use crate::style_fidelity::{style_features, StyleClassifier};
use anyhow::{anyhow, bail, Result};
use std::path::PathBuf;
use tedi_core::blob::Model;
use tedi_core::blob_write::AlignedBlob;
use tedi_core::stream::{Primer, Streamer};
use tedi_motion::dataset::{Dataset, Split};

#[derive(clap::Args, Clone, Debug)]
pub struct SwitchRequest {
    /// A model folder (meta, skeleton); its `model.tedi` unless --blob.
    #[arg(long)]
    pub model: PathBuf,
    #[arg(long)]
    pub blob: Option<PathBuf>,
    /// The dataset the classifier is fitted on (its styles).
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long)]
    pub from: String,
    #[arg(long)]
    pub to: String,
    /// Output frame of the switch.
    #[arg(long, default_value_t = 600)]
    pub switch_at: usize,
    /// Frames in all (default 10 minutes and 20 s at 30 fps).
    #[arg(long, default_value_t = 18600)]
    pub frames: usize,
    /// Frames of the blend (the live style command's default, 1 s).
    #[arg(long, default_value_t = 30)]
    pub fade: u32,
    #[arg(long, default_value_t = 4)]
    pub block: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The style's weight after the switch (1: as trained; up to 2, further from "any").
    #[arg(long, default_value_t = 1.0)]
    pub strength: f64,
    /// Also write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct SwitchReport {
    pub from: String,
    pub to: String,
    pub frames: usize,
    pub switch_at: usize,
    pub fade: u32,
    pub block: usize,
    pub seed: u64,
    pub strength: f64,
    /// Share of the windows before the switch (after the first 2 s) labelled A.
    pub before_share: f64,
    /// Share of the windows from 2 s after the switch to the end labelled B.
    pub after_share: f64,
    /// B's share among the windows starting in each second after the switch (first 10 s).
    pub per_second: Vec<f64>,
    /// Every style's share of the windows from 2 s after the switch on (the classifier's order).
    pub after_labels: Vec<(String, f64)>,
    /// Seconds after the switch until it settled (`None`: it never did).
    pub settled_s: Option<f64>,
    /// The lowest 500-frame block of running variance after the switch over the data's own
    /// lowest block (the validation clips pooled): below 1 is calmer than any stretch of data.
    pub lowest_block_over_data: f64,
    /// Mean running variance after the switch over the data's.
    pub mean_variance_over_data: f64,
}

const STRIDE: usize = 8;

/// Streams and scores one switch.
pub fn style_switch(req: &SwitchRequest) -> Result<SwitchReport> {
    let b = Bundle::load(&req.model)?;
    let blob_path = req.blob.clone().unwrap_or_else(|| req.model.join("model.tedi"));
    let bytes = tedi_motion::read_bytes_capped(&blob_path, 16 << 20)
        .map_err(|e| anyhow!("reading blob {}: {e}", blob_path.display()))?;
    let aligned = AlignedBlob::new(&bytes);
    let m = Model::parse(aligned.bytes()).map_err(|e| anyhow!("{}: {e}", blob_path.display()))?;
    let table = m.styles.as_ref().ok_or_else(|| anyhow!("{}: the blob has no style table", blob_path.display()))?;
    let index = |name: &str| {
        table.index(name).ok_or_else(|| {
            let names: Vec<&str> = table.names().collect();
            anyhow!("style '{name}' is not one of the blob's ({})", names.join(", "))
        })
    };
    let (from, to) = (index(&req.from)?, index(&req.to)?);
    let fps = m.dims.fps.max(1);
    // After the switch: two 500-frame blocks of running variance (the first is skipped).
    if req.switch_at < 4 * fps || req.frames < req.switch_at + 1050 {
        bail!(
            "--switch-at is {} and --frames {}: the switch must be at least 4 s in ({} frames) and --frames at least 1,050 past it ({})",
            req.switch_at,
            req.frames,
            4 * fps,
            req.switch_at.max(4 * fps) + 1050
        );
    }
    let schedule = m.schedule_for_block(req.block).map_err(|e| anyhow!("{e}"))?;
    let ds = Dataset::load(&req.dataset)?;
    let skel = &b.meta.skeleton;
    let classifier = StyleClassifier::fit(&ds, skel, fps as f64)
        .ok_or_else(|| anyhow!("{} has no styles to fit the classifier on", req.dataset.display()))?;
    // The primer: the start of A's first validation clip long enough for the window.
    let (window, c) = (m.dims.window, m.dims.channels);
    let clip = ds
        .header
        .clips
        .iter()
        .find(|cl| cl.split == Split::Val && cl.style.as_deref() == Some(req.from.as_str()) && cl.frames >= window);
    let primer = match clip {
        Some(cl) => {
            let mut f = ds.clip_features(cl)[..window * c].to_vec();
            b.meta.normalization.normalize(&mut f);
            crate::quantize::buffer_frames(&f, m.dims.buffer_frac_bits)
        }
        None => bail!("{} has no validation clip of style '{}' of {window} frames", req.dataset.display(), req.from),
    };
    let mut arena = vec![0i16; Streamer::arena_len(&m)];
    let mut st =
        Streamer::new(&m, schedule, &mut arena, Primer::Frames(&primer), req.seed).map_err(|e| anyhow!("{e}"))?;
    st.set_style(from, 0).map_err(|e| anyhow!("{e}"))?;
    let scale = (1u32 << m.dims.buffer_frac_bits) as f32;
    let mut raw = Vec::with_capacity(req.frames * c);
    let mut frame = vec![0i16; c];
    for i in 0..req.frames {
        if i == req.switch_at {
            let w = (req.strength * 32768.0).round();
            if !(0.0..=65535.0).contains(&w) {
                bail!("--strength {} must be within 0..2", req.strength);
            }
            st.set_style_mix(tedi_core::style::StyleMix::strong(to, w as u16), req.fade).map_err(|e| anyhow!("{e}"))?;
        }
        st.next_frame_with(&Default::default(), &mut frame).map_err(|e| anyhow!("{e}"))?;
        raw.extend(frame.iter().map(|&v| v as f32 / scale));
    }
    b.meta.normalization.denormalize(&mut raw);
    let decoded = Decoded::new(skel, &raw, fps as f64);
    let windows = style_features(skel, &decoded, fps as f64);
    let want = |name: &str| classifier.styles.iter().position(|s| s == name);
    let (wa, wb) = (want(&req.from), want(&req.to));
    let labels: Vec<usize> = windows.iter().map(|w| classifier.classify(w)).collect();
    // Window k starts at frame k * STRIDE.
    let share = |lo: usize, hi: usize, target: Option<usize>| {
        let ks: Vec<usize> = (lo.div_ceil(STRIDE)..labels.len()).take_while(|k| k * STRIDE < hi).collect();
        if ks.is_empty() {
            return 0.0;
        }
        ks.iter().filter(|&&k| Some(labels[k]) == target).count() as f64 / ks.len() as f64
    };
    let s = req.switch_at;
    let end = req.frames;
    let before_share = share(2 * fps, s.saturating_sub(32), wa);
    let after_share = share(s + 2 * fps, end, wb);
    let after_labels = classifier
        .styles
        .iter()
        .enumerate()
        .map(|(i, name)| (name.clone(), share(s + 2 * fps, end, Some(i))))
        .collect();
    let per_second: Vec<f64> = (0..10).map(|k| share(s + k * fps, s + (k + 1) * fps, wb)).collect();
    let steady = share(s + 10 * fps, end, wb);
    let settled_s = (0..(end - s) / fps)
        .take_while(|d| s + (d + 4) * fps <= end)
        .find(|&d| steady > 0.0 && share(s + d * fps, s + (d + 4) * fps, wb) >= 0.8 * steady)
        .map(|d| d as f64);
    // Collapse: the stream after the switch against every validation clip (one style's are
    // too short for 500-frame blocks).
    let reference = Reference::new(&ds, skel, fps as f64);
    let after: Vec<f32> = raw[s * c..].to_vec();
    let running = running_variance(skel, &Decoded::new(skel, &after, fps as f64));
    let lowest = crate::eval::lowest_block(&running, 1);
    let mean = running.iter().sum::<f64>() / running.len().max(1) as f64;
    Ok(SwitchReport {
        from: req.from.clone(),
        to: req.to.clone(),
        frames: req.frames,
        switch_at: s,
        fade: req.fade,
        block: req.block,
        seed: req.seed,
        strength: req.strength,
        before_share,
        after_share,
        per_second,
        after_labels,
        settled_s,
        lowest_block_over_data: lowest / reference.block_min.max(1e-12),
        mean_variance_over_data: mean / reference.data.mean_running_variance.max(1e-12),
    })
}

impl SwitchReport {
    pub fn line(&self) -> String {
        format!(
            "{} -> {} x{} at frame {} (blend {} frames, B = {}, seed {}): before {:.0}% {}, after {:.0}% {}, settled {}, lowest block {:.2}x the data's, mean running variance {:.2}x; per second after: {}",
            self.from,
            self.to,
            self.strength,
            self.switch_at,
            self.fade,
            self.block,
            self.seed,
            100.0 * self.before_share,
            self.from,
            100.0 * self.after_share,
            self.to,
            self.settled_s.map_or("never".to_string(), |d| format!("after {d:.0} s")),
            self.lowest_block_over_data,
            self.mean_variance_over_data,
            self.per_second.iter().map(|v| format!("{:.0}%", 100.0 * v)).collect::<Vec<_>>().join(" ")
        ) + &format!(
            "; after the switch the windows are labelled {}",
            self.after_labels
                .iter()
                .filter(|(_, v)| *v >= 0.005)
                .map(|(n, v)| format!("{n} {:.0}%", 100.0 * v))
                .collect::<Vec<_>>()
                .join(", ")
        )
    }
}
