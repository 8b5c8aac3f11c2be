//! `tedi-sim soak`: a long fixed-point run with nothing but the core, checking what must hold
//! for hours in front of people: no saturation storms (counted per layer), poses in range
//! (orthonormal rotations, a sane root height), constant memory, no collapse (running pose
//! variance over the whole run), and determinism (a hash of every frame).

use crate::model::BlobBytes;
use anyhow::Result;
use std::path::Path;
use std::time::Instant;
use tedi_core::decode::Decoder;
use tedi_core::stream::{Primer, Streamer};

#[derive(Clone, Debug, Default)]
pub struct SoakReport {
    pub frames: u64,
    pub seconds: f64,
    /// Saturations per network layer, and in the sampler (posterior, controls).
    pub layer_saturations: Vec<u32>,
    pub sampler_saturations: u32,
    pub root_height: (f64, f64),
    /// Largest |R^T R - I| entry over every decoded rotation.
    pub worst_orthonormality: f64,
    /// Running variance (50-frame windows, stride 10) of root-space joint positions, m^2:
    /// mean over the run, lowest 500-frame block mean, and first and last tenth's means.
    pub variance_mean: f64,
    pub variance_lowest_block: f64,
    pub variance_first_tenth: f64,
    pub variance_last_tenth: f64,
    /// Resident memory (KiB) after the first tenth and at the end.
    pub rss_kib: (u64, u64),
    /// FNV-1a over every frame's i16 values.
    pub hash: u64,
}

impl SoakReport {
    /// The report as one JSON object; `block` and `seed` name the run. The hash is the text
    /// report's hex string, so it compares as printed.
    pub fn to_json(&self, block: usize, seed: u64) -> serde_json::Value {
        serde_json::json!({
            "frames": self.frames,
            "block": block,
            "seed": seed,
            "seconds": self.seconds,
            "layer_saturations": self.layer_saturations,
            "sampler_saturations": self.sampler_saturations,
            "root_height_m": [self.root_height.0, self.root_height.1],
            "worst_orthonormality": self.worst_orthonormality,
            "variance_mean_m2": self.variance_mean,
            "variance_lowest_block_m2": self.variance_lowest_block,
            "variance_first_tenth_m2": self.variance_first_tenth,
            "variance_last_tenth_m2": self.variance_last_tenth,
            "rss_kib": [self.rss_kib.0, self.rss_kib.1],
            "hash": format!("{:016x}", self.hash),
        })
    }
}

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1).and_then(|v| v.parse::<u64>().ok()))
        .map_or(0, |pages| pages * 4)
}

/// Soaks `model` (a blob file; the bundled default model when `None`).
pub fn run(model: Option<&Path>, frames: u64, block: usize, seed: u64, progress: bool) -> Result<SoakReport> {
    if frames == 0 {
        anyhow::bail!("--frames must be at least 1 (a soak of no frames measures nothing)");
    }
    let blob = BlobBytes::load(model)?;
    let model = blob.parse()?;
    let schedule = model.schedule_for_block(block).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut arena = vec![0i16; Streamer::arena_len(&model)];
    let mut st =
        Streamer::new(&model, schedule, &mut arena, Primer::Bundled(0), seed).map_err(|e| anyhow::anyhow!("{e}"))?;
    let (c, j) = (model.dims.channels, model.dims.joints);
    let mut dec = Decoder::new();
    let mut frame = vec![0i16; c];
    let mut r = SoakReport { root_height: (f64::MAX, f64::MIN), hash: 0xcbf2_9ce4_8422_2325, ..Default::default() };
    // Joint positions (root space, metres) of the last 50 frames, for the running variance.
    let window = 50usize;
    let mut ring = vec![0f64; window * 3 * j];
    // Running statistics of the window variances, so memory stays constant however long the
    // run: the number of windows is known ahead (one every 10 frames once 50 are in).
    let windows = if frames >= window as u64 { (frames - window as u64) / 10 + 1 } else { 0 };
    let tenth = (windows / 10).max(1);
    let mut acc = VarianceAcc { lowest_block: f64::MAX, ..Default::default() };
    let t0 = Instant::now();
    for i in 0..frames {
        st.next_frame(&mut frame).map_err(|e| anyhow::anyhow!("{e}"))?;
        for v in &frame {
            for b in v.to_le_bytes() {
                r.hash = (r.hash ^ b as u64).wrapping_mul(0x0100_0000_01b3);
            }
        }
        let pose = dec.decode(&model, &frame);
        let h = pose.root[1].to_num::<f64>();
        r.root_height = (r.root_height.0.min(h), r.root_height.1.max(h));
        if i % 16 == 0 {
            for m in &pose.rotations {
                let v = m.map(|x| x.to_num::<f64>());
                for a in 0..3 {
                    for b in 0..3 {
                        let d: f64 =
                            (0..3).map(|k| v[3 * k + a] * v[3 * k + b]).sum::<f64>() - f64::from(u8::from(a == b));
                        r.worst_orthonormality = r.worst_orthonormality.max(d.abs());
                    }
                }
            }
        }
        let slot = (i as usize) % window;
        for k in 0..3 * j {
            ring[slot * 3 * j + k] = Decoder::raw_q16(&model, &frame, 4 + k) as f64 / 65536.0;
        }
        if i as usize + 1 >= window && (i as usize + 1 - window) % 10 == 0 {
            let mut var = 0f64;
            for k in 0..3 * j {
                let mean = (0..window).map(|w| ring[w * 3 * j + k]).sum::<f64>() / window as f64;
                var += (0..window).map(|w| (ring[w * 3 * j + k] - mean).powi(2)).sum::<f64>() / window as f64;
            }
            acc.push(var / (3 * j) as f64, windows, tenth);
        }
        if i + 1 == frames / 10 {
            r.rss_kib.0 = rss_kib();
        }
        if progress && (i + 1) % (frames / 20).max(1) == 0 {
            eprintln!("  {} / {frames} frames ({:.0} frames/s)", i + 1, (i + 1) as f64 / t0.elapsed().as_secs_f64());
        }
    }
    r.seconds = t0.elapsed().as_secs_f64();
    r.rss_kib.1 = rss_kib();
    r.frames = frames;
    r.layer_saturations = st.stats.saturations[..model.layers.len()].to_vec();
    r.sampler_saturations = st.sampler_saturations;
    let per = |sum: f64, n: u64| if n == 0 { 0.0 } else { sum / n as f64 };
    r.variance_mean = per(acc.sum, acc.count);
    r.variance_lowest_block = if acc.lowest_block == f64::MAX { r.variance_mean } else { acc.lowest_block };
    r.variance_first_tenth = per(acc.first.0, acc.first.1);
    r.variance_last_tenth = per(acc.last.0, acc.last.1);
    Ok(r)
}

/// Running figures of the per-window variances: overall sum, the lowest mean over complete
/// 500-frame blocks (50 windows), and the sums of the first and last tenth of the windows.
#[derive(Default)]
struct VarianceAcc {
    sum: f64,
    count: u64,
    block: (f64, u64),
    lowest_block: f64,
    first: (f64, u64),
    last: (f64, u64),
}

impl VarianceAcc {
    fn push(&mut self, v: f64, windows: u64, tenth: u64) {
        let index = self.count;
        self.sum += v;
        self.count += 1;
        self.block.0 += v;
        self.block.1 += 1;
        if self.block.1 == 50 {
            self.lowest_block = self.lowest_block.min(self.block.0 / 50.0);
            self.block = (0.0, 0);
        }
        if index < tenth {
            self.first.0 += v;
            self.first.1 += 1;
        }
        if index + tenth >= windows {
            self.last.0 += v;
            self.last.1 += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::VarianceAcc;

    #[test]
    fn running_figures_equal_the_stored_series() {
        let series: Vec<f64> = (0..1234).map(|i| 1.0 + ((i * 37) % 101) as f64 / 50.0).collect();
        let (n, tenth) = (series.len() as u64, (series.len() as u64 / 10).max(1));
        let mut acc = VarianceAcc { lowest_block: f64::MAX, ..Default::default() };
        for &v in &series {
            acc.push(v, n, tenth);
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let t = tenth as usize;
        assert!((acc.sum / acc.count as f64 - mean(&series)).abs() < 1e-12);
        assert!((acc.first.0 / acc.first.1 as f64 - mean(&series[..t])).abs() < 1e-12);
        assert!((acc.last.0 / acc.last.1 as f64 - mean(&series[series.len() - t..])).abs() < 1e-12);
        let lowest = series.chunks(50).filter(|c| c.len() == 50).map(mean).fold(f64::MAX, f64::min);
        assert!((acc.lowest_block - lowest).abs() < 1e-12);
    }
}
