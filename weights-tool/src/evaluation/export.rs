//! `export-model`: a training run packaged as a model folder (config, EMA weights, meta.json,
//! the sources and their licences, primers, log and loss plot).

use crate::bundle::Meta;
use crate::plot::{line_plot, Series};
use anyhow::{bail, Context, Result};
use std::path::Path;
use tedi_motion::dataset::{Dataset, Split};
use tedi_motion::features::{self, RootStart};

/// How to package a training run as a model folder.
pub struct ExportRequest<'a> {
    pub primers: usize,
    pub licence: &'a str,
    pub provenance: &'a str,
    pub default_schedule: usize,
}

pub fn export_model(run: &Path, dataset: &Path, out: &Path, req: &ExportRequest) -> Result<()> {
    let (primers, licence, provenance) = (req.primers, req.licence, req.provenance);
    let ds = Dataset::load(dataset)?;
    let h = &ds.header;
    std::fs::create_dir_all(out.join("primers"))?;
    let config = crate::config::Config::load(&run.join("config.json"))?;
    std::fs::copy(run.join("config.json"), out.join("config.json"))?;
    let weights = if run.join("ema.safetensors").exists() {
        run.join("ema.safetensors")
    } else {
        run.join("checkpoint/ema.safetensors")
    };
    std::fs::copy(&weights, out.join("ema.safetensors")).with_context(|| format!("copying {}", weights.display()))?;
    std::fs::copy(run.join("log.csv"), out.join("log.csv"))?;
    let meta = Meta {
        profile: h.profile.clone(),
        fps: h.fps,
        channels: h.channels,
        skeleton: h.skeleton.clone(),
        normalization: h.normalization.clone(),
        mirror: h.mirror.clone(),
        licence: licence.to_string(),
        provenance: provenance.to_string(),
        default_schedule: req.default_schedule,
        sources: h.sources.clone(),
        styles: if config.model.styles > 0 { h.styles.clone() } else { Vec::new() },
    };
    if req.default_schedule >= config.inference.len() {
        bail!("--default-schedule {} but the config has {} schedules", req.default_schedule, config.inference.len());
    }
    check_licence(licence, &h.sources, dataset)?;
    std::fs::write(out.join("meta.json"), serde_json::to_string_pretty(&meta)?)?;
    std::fs::write(out.join("SOURCES.md"), sources_card(&h.sources))?;
    // Primers: the first frames of validation clips (never trained on), 3 windows long so
    // they also serve as guides.
    let len = 3 * config.model.window;
    let mut written = 0;
    for clip in h.clips.iter().filter(|c| c.split == Split::Val && c.frames >= len) {
        if written == primers {
            break;
        }
        // Skip a leading rest-pose frame (datasets built with --keep-rest-frames have one).
        let all = features::decode(&h.skeleton, ds.clip_features(clip), h.fps, RootStart::default());
        let (all, _) = tedi_motion::skeleton::drop_leading_rest_frames(&all);
        if all.num_frames() < len {
            continue;
        }
        let m = all.slice(0, len);
        let name = clip.name.trim_end_matches(".bvh").replace('/', "_");
        std::fs::write(out.join("primers").join(format!("{name}.bvh")), h.skeleton.to_bvh(&m).write())?;
        written += 1;
    }
    // Loss plot from the log.
    let log = std::fs::read_to_string(run.join("log.csv"))?;
    let losses: Vec<f64> = log.lines().skip(1).filter_map(|l| l.split(',').nth(2)?.parse().ok()).collect();
    let ymax = losses.iter().copied().fold(0.0, f64::max);
    if let Some(png) = line_plot(&[Series { values: &losses, color: (40, 90, 200), reference: false }], 800, 400, ymax)
    {
        std::fs::write(out.join("loss.png"), png)?;
    }
    println!("wrote {} ({} primers, {} log rows)", out.display(), written, losses.len());
    Ok(())
}

/// A model trained on a non-commercial source must say so: `--licence` has to name the
/// restriction ("non-commercial" or "NC") when the dataset holds such clips.
pub fn check_licence(licence: &str, sources: &[tedi_motion::dataset::SourceLicence], dataset: &Path) -> Result<()> {
    let restricted: Vec<String> = sources
        .iter()
        .filter(|s| s.commercial == Some(false))
        .map(|s| format!("{} ({} clips: {})", s.profile, s.clips, s.terms))
        .collect();
    let l = licence.to_ascii_lowercase();
    let says_so = l.contains("non-commercial") || l.contains("noncommercial") || licence.contains("NC");
    if !restricted.is_empty() && !says_so {
        bail!(
            "{} holds non-commercial clips: {}; --licence must say the model is non-commercial",
            dataset.display(),
            restricted.join("; ")
        );
    }
    Ok(())
}

/// The model card's list of sources: each with its clips and licence, and the CMU
/// acknowledgement where CMU data is in.
pub fn sources_card(sources: &[tedi_motion::dataset::SourceLicence]) -> String {
    let mut out = String::from("# Training data: sources and licences\n\n");
    if sources.is_empty() {
        out.push_str("The dataset this model was exported from records no sources (it predates source records).\n");
        return out;
    }
    out.push_str("| source (profile) | clips | licence | commercial use |\n|---|---|---|---|\n");
    for s in sources {
        let use_ = match s.commercial {
            Some(true) => "allowed",
            Some(false) => "**not allowed**",
            None => "not stated",
        };
        out.push_str(&format!("| {} | {} | {} | {use_} |\n", s.profile, s.clips, s.terms));
    }
    if sources.iter().any(|s| s.terms.contains("mocap.cs.cmu.edu")) {
        out.push_str(
            "\nThe data used in this project was obtained from mocap.cs.cmu.edu. The database was created with\nfunding from NSF EIA-0196217.\n",
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_commercial_source_must_be_named_in_the_licence_and_every_source_is_listed() {
        use tedi_motion::dataset::SourceLicence;
        use tedi_motion::profile::Licence;
        let source = |p: &str, l: Licence| SourceLicence {
            profile: p.into(),
            terms: l.terms.into(),
            commercial: l.commercial,
            clips: 3,
        };
        let cmu = vec![source("cmu-dance", Licence::CMU)];
        let mixed = vec![source("cmu-dance", Licence::CMU), source("bandai-namco", Licence::BANDAI_NAMCO)];
        let ds = Path::new("data/x.tedids");
        assert!(check_licence("CMU terms", &cmu, ds).is_ok());
        let e = check_licence("CMU terms", &mixed, ds).unwrap_err().to_string();
        assert!(e.contains("data/x.tedids holds non-commercial clips: bandai-namco (3 clips: Bandai Namco"), "{e}");
        assert!(check_licence("CC BY-NC 4.0 (non-commercial)", &mixed, ds).is_ok());
        let card = sources_card(&mixed);
        assert!(card.contains("| bandai-namco | 3 | Bandai Namco Research Motion Dataset: CC BY-NC 4.0"), "{card}");
        assert!(card.contains("**not allowed**") && card.contains("funding from NSF EIA-0196217"), "{card}");
        assert!(sources_card(&[]).contains("records no sources"));
    }
}
