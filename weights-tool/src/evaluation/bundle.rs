//! A trained model folder: `config.json`, `ema.safetensors` (EMA weights), `meta.json`
//! (skeleton, normalisation, provenance) and `primers/*.bvh` (30 fps clips on the model
//! skeleton, at least one window long).

use crate::config::Config;
use crate::model::Tedi;
use crate::train::load_safetensors;
use anyhow::{bail, Context, Result};
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tedi_motion::features::{self, FeatureMirror, Normalization};
use tedi_motion::Skeleton;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Meta {
    pub profile: String,
    pub fps: f64,
    pub channels: usize,
    pub skeleton: Skeleton,
    pub normalization: Normalization,
    pub mirror: FeatureMirror,
    pub licence: String,
    pub provenance: String,
    /// Index into the config's `inference` list used when none is asked for.
    #[serde(default)]
    pub default_schedule: usize,
    /// Every source of the training data with its licence (from the dataset).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sources: Vec<tedi_motion::dataset::SourceLicence>,
    /// The style table's names after "any" (row 0), when the network has a style input.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub styles: Vec<String>,
}

pub struct Bundle {
    pub dir: PathBuf,
    pub config: Config,
    pub meta: Meta,
    pub model: Tedi,
}

impl Bundle {
    pub fn load(dir: &Path) -> Result<Bundle> {
        let config = Config::load(&dir.join("config.json"))?;
        let meta: Meta = serde_json::from_str(
            &std::fs::read_to_string(dir.join("meta.json"))
                .with_context(|| format!("reading {}/meta.json", dir.display()))?,
        )
        .with_context(|| format!("parsing {}/meta.json", dir.display()))?;
        if meta.channels != features::layout(&meta.skeleton).channels() {
            bail!("meta.json: {} channels do not match its skeleton", meta.channels);
        }
        let device = Device::flex();
        let mut model = Tedi::new(&config.model, meta.channels, &device);
        load_safetensors(&mut model, &dir.join("ema.safetensors"))?;
        Ok(Bundle { dir: dir.to_path_buf(), config, meta, model })
    }

    pub fn primer_names(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(self.dir.join("primers"))
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_suffix(".bvh")).map(str::to_string))
                    .collect()
            })
            .unwrap_or_default();
        names.sort();
        names
    }

    /// Normalised features of a primer (bundled name or BVH path), first `window` frames.
    /// The style mix that asks for style `name` (one-hot over the table: "any" is row 0).
    ///
    /// # Errors
    /// A network without a style input, or a name not in its table (the names listed).
    pub fn style_mix(&self, name: &str) -> Result<Vec<f32>> {
        let rows = self.config.model.styles;
        if rows == 0 {
            bail!("style '{name}': this model has no style input (model.styles is 0)");
        }
        let row = if name == tedi_motion::styles::ANY {
            0
        } else {
            match self.meta.styles.iter().position(|s| s == name) {
                Some(i) => i + 1,
                None => bail!("style '{name}' is not one of this model's: any, {}", self.meta.styles.join(", ")),
            }
        };
        if row >= rows {
            bail!("style '{name}' is row {row} of a table of {rows} (meta.json and config.json disagree)");
        }
        let mut mix = vec![0f32; rows];
        mix[row] = 1.0;
        Ok(mix)
    }

    pub fn primer(&self, name_or_path: &str) -> Result<Vec<f32>> {
        let bundled = self.dir.join("primers").join(format!("{name_or_path}.bvh"));
        let path = if bundled.exists() { bundled } else { PathBuf::from(name_or_path) };
        let clip = tedi_motion::load_clip_on(&path, &self.meta.skeleton)
            .with_context(|| format!("primer '{name_or_path}' (bundled: {:?})", self.primer_names()))?;
        let (mut f, _) = features::encode(&self.meta.skeleton, &clip);
        let k = self.config.model.window;
        let c = self.meta.channels;
        if f.len() < k * c {
            bail!("primer '{name_or_path}' has {} frames at 30 fps, the model needs {k}", f.len() / c);
        }
        f.truncate(k * c);
        self.meta.normalization.normalize(&mut f);
        Ok(f)
    }
}
