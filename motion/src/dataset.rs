//! Dataset files: the features of many clips at 30 fps, a deterministic train/validation split
//! by clip, and the normalisation statistics of the training split.
//!
//! Format (little endian), version 1:
//! ```text
//! magic  b"TEDIDSET"
//! u32    format version
//! u64    header length in bytes, then the header as JSON (DatasetHeader)
//! u64    number of f32 values, then the raw (not normalised) features, frame-major
//! u32    CRC-32 (IEEE) of every byte before it
//! ```

use crate::features::{self, FeatureMirror, Normalization, RootStart};
use crate::skeleton::{Motion, Skeleton, MODEL_FPS};
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const MAGIC: &[u8; 8] = b"TEDIDSET";
pub const VERSION: u32 = 1;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClipEntry {
    /// Path relative to the dataset's source folder.
    pub name: String,
    pub split: Split,
    /// Clips sharing a group always land on the same side (dance partners).
    pub group: String,
    /// First frame of this clip in the data.
    pub start: usize,
    pub frames: usize,
    /// Where the clip starts in the world (to put decoded motion back in place).
    pub root_start: [f64; 3],
    /// The clip's style (from the dataset's labels file), when the dataset has styles.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub style: Option<String>,
}

/// One source family of a dataset's clips (by the profile its files were read with) and the
/// terms they come under.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SourceLicence {
    pub profile: String,
    pub terms: String,
    /// Whether a model trained on these clips may be used commercially; `None`: not stated.
    pub commercial: Option<bool>,
    pub clips: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetHeader {
    pub profile: String,
    pub fps: f64,
    pub channels: usize,
    pub channel_names: Vec<String>,
    pub contact_speed_threshold: f64,
    pub skeleton: Skeleton,
    pub clips: Vec<ClipEntry>,
    /// Statistics of the training split.
    pub normalization: Normalization,
    pub mirror: FeatureMirror,
    /// Clips of the source folder that were not used, with the reason.
    pub skipped: Vec<(String, String)>,
    /// The styles the clips are labelled with, sorted (empty: no styles).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub styles: Vec<String>,
    /// Every source family of the clips with its licence (empty in datasets written before
    /// sources were recorded).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sources: Vec<SourceLicence>,
}

impl DatasetHeader {
    /// Whether some clip's source forbids commercial use, or does not say.
    pub fn non_commercial_sources(&self) -> Vec<&SourceLicence> {
        self.sources.iter().filter(|s| s.commercial != Some(true)).collect()
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub header: DatasetHeader,
    /// Raw features, `frames * channels`.
    pub data: Vec<f32>,
}

#[derive(Debug)]
pub struct DatasetError(pub String);

impl std::fmt::Display for DatasetError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "dataset: {}", self.0)
    }
}
impl std::error::Error for DatasetError {}

fn derr<T>(m: impl Into<String>) -> Result<T, DatasetError> {
    Err(DatasetError(m.into()))
}

/// The clip group used by the split. CMU salsa clips n and n + 15 (n = 1..15) are the two
/// partners of one dance and share a group; every other clip is its own group.
pub fn group_key(rel_path: &str) -> String {
    let p = Path::new(rel_path);
    let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or(rel_path);
    let parent = p.parent().and_then(|s| s.to_str()).unwrap_or("");
    if parent.rsplit('/').next() == Some("salsa") {
        if let Ok(n) = stem.parse::<u32>() {
            if (1..=30).contains(&n) {
                return format!("{parent}/pair{:02}", (n - 1) % 15 + 1);
            }
        }
    }
    rel_path.to_string()
}

fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf29ce484222325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100000001b3))
}

/// How [`assign_splits_with`] chooses the validation clips.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SplitRule {
    /// Share of each stratum's frames held out.
    pub val_fraction: f64,
    /// And at least this many frames per stratum (where it has groups to spare).
    pub val_min_frames: usize,
    /// Strata by style (clips without one by folder) instead of by folder.
    pub by_style: bool,
    /// Clip names start with their source folder (`cmu-dance/salsa/01.bvh`): the order of
    /// groups is hashed on the name within the source, so a folder's split is the one it gets
    /// alone, whatever it is combined with.
    pub sources_prefixed: bool,
}

impl SplitRule {
    pub const fn fraction(val_fraction: f64) -> SplitRule {
        SplitRule { val_fraction, val_min_frames: 0, by_style: false, sources_prefixed: false }
    }
}

/// Deterministic split: within each folder (stratum), groups are ordered by a hash of their
/// name and moved to validation until the folder's validation frames reach `val_fraction`.
/// A folder with a single group stays in training.
pub fn assign_splits(clips: &mut [ClipEntry], val_fraction: f64) {
    assign_splits_with(clips, &SplitRule::fraction(val_fraction));
}

/// [`assign_splits`] with a [`SplitRule`]: strata by style or folder, a floor on the held-out
/// frames. Groups move in one hash order, so a larger share or floor only adds validation
/// clips to those of a smaller one.
pub fn assign_splits_with(clips: &mut [ClipEntry], rule: &SplitRule) {
    let stratum_of = |c: &ClipEntry| match (&c.style, rule.by_style) {
        (Some(s), true) => format!("style:{s}"),
        _ => stratum(&c.name),
    };
    let hashed = |group: &str| -> u64 {
        let within = if rule.sources_prefixed { group.split_once('/').map_or(group, |(_, rest)| rest) } else { group };
        fnv1a(within)
    };
    let mut strata: Vec<String> = clips.iter().map(stratum_of).collect();
    strata.sort();
    strata.dedup();
    for s in strata {
        let mut groups: Vec<(u64, String, usize)> = Vec::new();
        let mut total = 0usize;
        for c in clips.iter().filter(|c| stratum_of(c) == s) {
            total += c.frames;
            match groups.iter_mut().find(|g| g.1 == c.group) {
                Some(g) => g.2 += c.frames,
                None => groups.push((hashed(&c.group), c.group.clone(), c.frames)),
            }
        }
        groups.sort();
        let mut val_groups = Vec::new();
        let mut val_frames = 0usize;
        for g in &groups {
            let enough = val_frames as f64 >= rule.val_fraction * total as f64 && val_frames >= rule.val_min_frames;
            if groups.len() - val_groups.len() <= 1 || enough {
                break;
            }
            val_frames += g.2;
            val_groups.push(g.1.clone());
        }
        for c in clips.iter_mut().filter(|c| stratum_of(c) == s) {
            c.split = if val_groups.contains(&c.group) { Split::Val } else { Split::Train };
        }
    }
}

fn stratum(name: &str) -> String {
    Path::new(name).parent().and_then(|p| p.to_str()).unwrap_or("").to_string()
}

/// Every `.bvh` below `dir`, sorted, as (relative name, path).
pub fn find_bvh_files(dir: &Path) -> Result<Vec<(String, std::path::PathBuf)>, DatasetError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = std::fs::read_dir(&d).map_err(|e| DatasetError(format!("cannot list {}: {e}", d.display())))?;
        for e in entries {
            let e = e.map_err(|e| DatasetError(format!("cannot list {}: {e}", d.display())))?;
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x.eq_ignore_ascii_case("bvh")) {
                let rel = p.strip_prefix(dir).unwrap_or(&p).to_string_lossy().replace('\\', "/");
                out.push((rel, p));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// [`find_bvh_files`] over several folders. One folder: its clips' names as there. Several:
/// each name prefixed with its folder's name (`cmu-dance/salsa/01.bvh`), so clips of two sources
/// stay apart and the split groups them by source; two folders of one name are refused, as is
/// a folder without BVH files.
pub fn find_bvh_files_in(dirs: &[std::path::PathBuf]) -> Result<Vec<(String, std::path::PathBuf)>, DatasetError> {
    let mut out = Vec::new();
    let mut seen: Vec<String> = Vec::new();
    for dir in dirs {
        let files = find_bvh_files(dir)?;
        if files.is_empty() {
            return derr(format!("no .bvh files under {}", dir.display()));
        }
        if dirs.len() == 1 {
            return Ok(files);
        }
        let base = dir.file_name().map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned());
        if seen.contains(&base) {
            return derr(format!("two --input folders are named '{base}': give folders of different names"));
        }
        seen.push(base.clone());
        out.extend(files.into_iter().map(|(rel, p)| (format!("{base}/{rel}"), p)));
    }
    Ok(out)
}

/// Keeps one file of each take across the folders of [`find_bvh_files_in`]: a file whose
/// file name is already under an earlier folder (`cmu-cgspeed-mb2/02/02_01.bvh` after
/// `cmu-daz-extra/02/02_01.bvh`) is removed. Returns the removed names with the kept copy.
pub fn once_per_take(files: &mut Vec<(String, std::path::PathBuf)>) -> Vec<(String, String)> {
    let source = |name: &str| name.split_once('/').map_or("", |(s, _)| s).to_string();
    let take = |name: &str| name.rsplit('/').next().unwrap_or(name).to_string();
    let mut kept: Vec<(String, String, String)> = Vec::new();
    let mut removed = Vec::new();
    files.retain(|(name, _)| {
        let (s, t) = (source(name), take(name));
        if let Some(first) = kept.iter().find(|k| k.1 == t && k.0 != s) {
            removed.push((name.clone(), format!("the same take as {}, kept", first.2)));
            return false;
        }
        kept.push((s, t, name.clone()));
        true
    });
    removed
}

/// A clip ready to go into a dataset.
pub struct PreparedClip {
    pub name: String,
    pub skeleton: Skeleton,
    pub motion: Motion,
}

/// A clip played at another speed, added to the training split when the clip it comes from
/// (`of`, a [`PreparedClip`] name) is a training clip.
pub struct SpeedVariant {
    pub of: String,
    pub speed: f64,
    pub skeleton: Skeleton,
    pub motion: Motion,
}

/// Builds a dataset from prepared clips (all on one skeleton topology). Clips shorter than
/// `min_frames` are skipped and listed in `header.skipped`.
pub fn build(clips: Vec<PreparedClip>, val_fraction: f64, min_frames: usize) -> Result<Dataset, DatasetError> {
    build_with_speeds(clips, Vec::new(), val_fraction, min_frames)
}

/// What [`build_with`] does beyond the clips: the split, the shortest clip, the styles.
pub struct BuildOptions<'a> {
    pub split: SplitRule,
    pub min_frames: usize,
    /// Labels every clip with a style (refusing unlabelled ones); `None`: no styles.
    pub styles: Option<&'a crate::styles::StyleLabels>,
}

/// [`build`] with speed variants of the training clips (augmentation). The split is decided on
/// the clips alone, so the validation clips are those [`build`] would choose; a variant of a
/// validation clip is left out (listed in `header.skipped`), and variants count in the
/// normalisation statistics like any training clip. Variant entries are named
/// `NAME@SPEEDx` and share their clip's group.
pub fn build_with_speeds(
    clips: Vec<PreparedClip>,
    variants: Vec<SpeedVariant>,
    val_fraction: f64,
    min_frames: usize,
) -> Result<Dataset, DatasetError> {
    build_with(clips, variants, &BuildOptions { split: SplitRule::fraction(val_fraction), min_frames, styles: None })
}

/// [`build_with_speeds`] with [`BuildOptions`]: with styles, every clip is labelled (a speed
/// variant takes its clip's style) and the header lists the styles.
pub fn build_with(
    clips: Vec<PreparedClip>,
    variants: Vec<SpeedVariant>,
    options: &BuildOptions,
) -> Result<Dataset, DatasetError> {
    let min_frames = options.min_frames;
    let (labels, styles) = match options.styles {
        Some(l) => {
            // Clips too short to keep need no label.
            let kept = |c: &PreparedClip| c.motion.num_frames() >= min_frames;
            let names: Vec<&str> = clips.iter().filter(|c| kept(c)).map(|c| c.name.as_str()).collect();
            let styles = l.label(&names)?.1;
            let labels = clips.iter().map(|c| l.style_of(&c.name).filter(|_| kept(c)).map(str::to_string)).collect();
            (labels, styles)
        }
        None => (vec![None; clips.len()], Vec::new()),
    };
    let mut skipped = Vec::new();
    let mut reference: Option<Skeleton> = None;
    let mut entries = Vec::new();
    let mut data = Vec::new();
    // Clips and variants must share one topology: joint names and parents.
    let names = |s: &Skeleton| s.joints.iter().map(|j| (j.name.clone(), j.parent)).collect::<Vec<_>>();
    for (c, style) in clips.into_iter().zip(labels) {
        if c.motion.num_frames() < min_frames {
            skipped
                .push((c.name.clone(), format!("{} frames at 30 fps, fewer than {min_frames}", c.motion.num_frames())));
            continue;
        }
        match &reference {
            None => reference = Some(c.skeleton.clone()),
            Some(r) => {
                if names(r) != names(&c.skeleton) {
                    let (a, b) = (names(r), names(&c.skeleton));
                    let missing: Vec<&str> =
                        a.iter().filter(|j| !b.iter().any(|k| k.0 == j.0)).map(|j| j.0.as_str()).collect();
                    let extra: Vec<&str> =
                        b.iter().filter(|j| !a.iter().any(|k| k.0 == j.0)).map(|j| j.0.as_str()).collect();
                    let what = match (missing.is_empty(), extra.is_empty()) {
                        (true, true) => "the same joints, other parents or order".to_string(),
                        _ => format!(
                            "lacks {}; has {} the first has not",
                            if missing.is_empty() { "nothing".to_string() } else { missing.join(", ") },
                            if extra.is_empty() { "nothing".to_string() } else { extra.join(", ") }
                        ),
                    };
                    return derr(format!(
                        "{}: skeleton differs from the first clip's ({} vs {}): {what}",
                        c.name, c.skeleton.profile, r.profile
                    ));
                }
            }
        }
        // Encode on the clip's own skeleton (its own bone lengths), so positions are exact.
        let (f, start): (Vec<f32>, RootStart) = features::encode(&c.skeleton, &c.motion);
        entries.push(ClipEntry {
            group: group_key(&c.name),
            name: c.name,
            split: Split::Train,
            start: data.len() / features::layout(&c.skeleton).channels(),
            frames: c.motion.num_frames(),
            root_start: [start.heading, start.x, start.z],
            style,
        });
        data.extend(f);
    }
    let Some(skeleton) = reference else {
        return derr("no usable clips");
    };
    assign_splits_with(&mut entries, &options.split);
    for v in variants {
        let name = format!("{}@{}x", v.of, v.speed);
        let Some(of) = entries.iter().find(|e| e.name == v.of).map(|e| (e.split, e.group.clone(), e.style.clone()))
        else {
            skipped.push((name, format!("its clip '{}' is not in the dataset (skipped or absent)", v.of)));
            continue;
        };
        if of.0 != Split::Train {
            skipped.push((name, "a variant of a validation clip".to_string()));
            continue;
        }
        if v.motion.num_frames() < min_frames {
            skipped.push((name, format!("{} frames at 30 fps, fewer than {min_frames}", v.motion.num_frames())));
            continue;
        }
        if names(&skeleton) != names(&v.skeleton) {
            return derr(format!("{name}: skeleton differs from the first clip's"));
        }
        let (f, start): (Vec<f32>, RootStart) = features::encode(&v.skeleton, &v.motion);
        entries.push(ClipEntry {
            name,
            split: Split::Train,
            group: of.1,
            start: data.len() / features::layout(&skeleton).channels(),
            frames: v.motion.num_frames(),
            root_start: [start.heading, start.x, start.z],
            style: of.2,
        });
        data.extend(f);
    }
    let layout = features::layout(&skeleton);
    let c = layout.channels();
    let train_rows = entries
        .iter()
        .filter(|e| e.split == Split::Train)
        .flat_map(|e| (e.start..e.start + e.frames).map(|f| &data[f * c..(f + 1) * c]));
    let normalization = Normalization::from_frames(layout, train_rows);
    skipped.sort();
    let header = DatasetHeader {
        profile: skeleton.profile.clone(),
        fps: MODEL_FPS,
        channels: c,
        channel_names: features::channel_names(&skeleton),
        contact_speed_threshold: features::CONTACT_SPEED_THRESHOLD,
        mirror: FeatureMirror::new(&skeleton),
        skeleton,
        clips: entries,
        normalization,
        skipped,
        styles,
        sources: Vec::new(),
    };
    Ok(Dataset { header, data })
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], DatasetError> {
        match self.pos.checked_add(n).filter(|&e| e <= self.bytes.len()) {
            Some(e) => {
                let s = &self.bytes[self.pos..e];
                self.pos = e;
                Ok(s)
            }
            None => {
                derr(format!("truncated: {what} needs {n} bytes at offset {}, file has {}", self.pos, self.bytes.len()))
            }
        }
    }
}

impl Dataset {
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.header).unwrap_or_default();
        let mut out = Vec::with_capacity(32 + header.len() + self.data.len() * 4);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(header.len() as u64).to_le_bytes());
        out.extend_from_slice(&header);
        out.extend_from_slice(&(self.data.len() as u64).to_le_bytes());
        for v in &self.data {
            out.extend_from_slice(&v.to_le_bytes());
        }
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Dataset, DatasetError> {
        let mut reader = Reader { bytes, pos: 0 };
        if reader.take(8, "magic")? != MAGIC {
            return derr("not a TEDi dataset file (bad magic)");
        }
        let version = u32::from_le_bytes(reader.take(4, "version")?.try_into().unwrap_or([0; 4]));
        if version != VERSION {
            return derr(format!("format version {version}, this build reads version {VERSION}"));
        }
        let hlen = u64::from_le_bytes(reader.take(8, "header length")?.try_into().unwrap_or([0; 8]));
        let hlen = usize::try_from(hlen).map_err(|_| DatasetError("header length too large".into()))?;
        let header: DatasetHeader = serde_json::from_slice(reader.take(hlen, "header")?)
            .map_err(|e| DatasetError(format!("bad header: {e}")))?;
        let n = u64::from_le_bytes(reader.take(8, "data length")?.try_into().unwrap_or([0; 8]));
        let nbytes = usize::try_from(n)
            .ok()
            .and_then(|n| n.checked_mul(4))
            .ok_or_else(|| DatasetError("data length too large".into()))?;
        let raw = reader.take(nbytes, "feature data")?;
        let data: Vec<f32> = raw.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        let body_len = reader.pos;
        let crc = u32::from_le_bytes(reader.take(4, "CRC")?.try_into().unwrap_or([0; 4]));
        if reader.pos != bytes.len() {
            return derr(format!("{} unexpected bytes after the CRC", bytes.len() - reader.pos));
        }
        if crc32fast::hash(&bytes[..body_len]) != crc {
            return derr("CRC mismatch: the file is corrupted");
        }
        let c = header.channels;
        if c == 0 || data.len() % c != 0 || c != features::layout(&header.skeleton).channels() {
            return derr(format!("{} values do not form frames of {} channels", data.len(), c));
        }
        let frames = data.len() / c;
        for e in &header.clips {
            if e.start.checked_add(e.frames).is_none_or(|end| end > frames) {
                return derr(format!("clip '{}' runs past the data ({} frames)", e.name, frames));
            }
        }
        if header.normalization.mean.len() != c || header.normalization.std.len() != c {
            return derr("normalisation statistics do not match the channel count");
        }
        Ok(Dataset { header, data })
    }

    pub fn save(&self, path: &Path) -> Result<(), DatasetError> {
        // Write to a temporary name first so an interrupted run never leaves half a file.
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, self.to_bytes())
            .map_err(|e| DatasetError(format!("cannot write {}: {e}", tmp.display())))?;
        std::fs::rename(&tmp, path).map_err(|e| DatasetError(format!("cannot rename to {}: {e}", path.display())))
    }

    pub fn load(path: &Path) -> Result<Dataset, DatasetError> {
        let bytes = std::fs::read(path).map_err(|e| DatasetError(format!("cannot read {}: {e}", path.display())))?;
        Dataset::from_bytes(&bytes).map_err(|e| DatasetError(format!("{}: {}", path.display(), e.0)))
    }

    pub fn clip_features(&self, clip: &ClipEntry) -> &[f32] {
        let c = self.header.channels;
        &self.data[clip.start * c..(clip.start + clip.frames) * c]
    }

    /// Counts per split: (clips, frames).
    pub fn split_counts(&self, split: Split) -> (usize, usize) {
        let it = self.header.clips.iter().filter(|c| c.split == split);
        (it.clone().count(), it.map(|c| c.frames).sum())
    }
}

/// Usable window starts of one split: (the clip's first frame, how many windows of `window`
/// frames start in it), for the clips at least one window long, in clip order.
pub fn window_starts(ds: &Dataset, split: Split, window: usize) -> Vec<(usize, usize)> {
    ds.header
        .clips
        .iter()
        .filter(|c| c.split == split && c.frames >= window)
        .map(|c| (c.start, c.frames - window + 1))
        .collect()
}

/// Mean activity (mean joint speed in root space plus root speed, m/s) of every window of
/// `window` frames of `split`, in the order of [`window_starts`].
pub fn window_activity(ds: &Dataset, split: Split, window: usize) -> Vec<f64> {
    let h = &ds.header;
    let l = features::layout(&h.skeleton);
    let c = h.channels;
    let frame_activity = |f: usize| -> f64 {
        let row = &ds.data[f * c..(f + 1) * c];
        let joints: f64 = (0..l.joints)
            .map(|j| {
                let v = &row[l.velocities() + 3 * j..l.velocities() + 3 * j + 3];
                ((v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) as f64).sqrt()
            })
            .sum();
        (joints / l.joints.max(1) as f64 + ((row[1] * row[1] + row[2] * row[2]) as f64).sqrt()) * h.fps
    };
    let mut out = Vec::new();
    for (start, n) in window_starts(ds, split, window) {
        // Prefix sums over the clip's frames, so each window's mean is one subtraction.
        let mut prefix = vec![0.0; n + window];
        for i in 0..n + window - 1 {
            prefix[i + 1] = prefix[i] + frame_activity(start + i);
        }
        out.extend((0..n).map(|s| (prefix[s + window] - prefix[s]) / window as f64));
    }
    out
}

/// Draw weight of a window of mean activity `a` when windows are drawn in proportion to
/// their motion (`train.motion_power`); a floor of 1 cm/s keeps every window reachable.
pub fn motion_weight(a: f64, power: f64) -> f64 {
    a.max(0.01).powf(power)
}

/// Share of draws, with windows weighted by `power`, whose activity is below `mps`.
pub fn idle_share(activity: &[f64], power: f64, mps: f64) -> f64 {
    let (mut idle, mut all) = (0.0, 0.0);
    for &a in activity {
        let w = motion_weight(a, power);
        all += w;
        if a < mps {
            idle += w;
        }
    }
    idle / all.max(f64::MIN_POSITIVE)
}
