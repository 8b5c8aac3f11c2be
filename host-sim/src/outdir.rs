//! What a run leaves in its output folder besides its files: rotated segments kept within
//! `--keep-files` / `--keep-bytes`, and staging folders of runs that did not finish.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Retention of rotated segments (`stream-NNNNNN.bvh` + `.jsonl` among `files`): the newest
/// `keep_files` segments, then the oldest deleted while they take more than `keep_bytes`; the
/// newest segment always stays. Deleted files leave `files`.
pub fn retain_segments(files: &mut Vec<PathBuf>, keep_files: Option<usize>, keep_bytes: Option<u64>) -> Result<()> {
    if keep_files.is_none() && keep_bytes.is_none() {
        return Ok(());
    }
    let segment_of = |p: &PathBuf| {
        let stem = p.file_stem()?.to_str()?;
        stem.strip_prefix("stream-").filter(|n| n.len() == 6 && n.bytes().all(|b| b.is_ascii_digit()))?;
        Some(stem.to_string())
    };
    let mut stems: Vec<String> = files.iter().filter_map(segment_of).collect();
    stems.sort();
    stems.dedup();
    let size = |stem: &str| -> u64 {
        files
            .iter()
            .filter(|f| segment_of(f).as_deref() == Some(stem))
            .filter_map(|f| f.metadata().ok())
            .map(|m| m.len())
            .sum()
    };
    let mut total: u64 = stems.iter().map(|s| size(s)).sum();
    let mut drop = Vec::new();
    for (i, stem) in stems.iter().enumerate() {
        let left = stems.len() - i;
        let over_count = keep_files.is_some_and(|k| left > k);
        let over_bytes = keep_bytes.is_some_and(|b| total > b);
        if left <= 1 || !(over_count || over_bytes) {
            break;
        }
        total -= size(stem);
        drop.push(stem.clone());
    }
    for f in files.iter().filter(|f| segment_of(f).is_some_and(|s| drop.contains(&s))) {
        std::fs::remove_file(f).with_context(|| format!("deleting the old segment {}", f.display()))?;
    }
    files.retain(|f| segment_of(f).is_none_or(|s| !drop.contains(&s)));
    Ok(())
}

/// The staging folder of a run inside OUT: this prefix and the process id.
pub const STAGE_PREFIX: &str = ".tedi-sim-partial-";

/// Removes the staging folders in `out` left by runs that ended without cleaning up (killed,
/// or the machine stopped): those whose process no longer exists (`/proc`; where there is no
/// `/proc`, none is removed). Returns the folders removed.
pub fn remove_stale_stages(out: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(out) else {
        return Vec::new();
    };
    let proc_fs = Path::new("/proc/self").exists();
    let mut removed = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name.to_str().and_then(|n| n.strip_prefix(STAGE_PREFIX)).and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        let gone = proc_fs && pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists();
        if gone && e.file_type().is_ok_and(|t| t.is_dir()) && std::fs::remove_dir_all(e.path()).is_ok() {
            removed.push(e.path());
        }
    }
    removed
}
