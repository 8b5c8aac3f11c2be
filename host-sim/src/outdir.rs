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

/// In a staging folder: the previous run's files that the new ones replace, moved aside.
const PREVIOUS: &str = "previous";
/// In a staging folder: present once every new file is complete and the old ones are aside,
/// so a run killed after it is finished forward, one killed before it rolled back.
const COMMIT: &str = "COMMIT";

/// Moves the staged `files` into `out`, all or nothing even if the process is killed part way:
/// the files they replace are first moved aside into the staging folder, then a commit mark is
/// written, then the new files go in. [`remove_stale_stages`] finishes an interrupted move
/// forward after the mark and puts the previous files back before it. Returns the files'
/// places in `out`.
///
/// # Errors
/// A rename that fails, naming the file (the previous files are put back).
pub fn move_into_place(stage: &Path, out: &Path, all: &[PathBuf]) -> Result<Vec<PathBuf>> {
    // Rotated segments are moved into `out` as each completes: those stay as they are.
    let files: Vec<&PathBuf> = all.iter().filter(|f| f.parent() == Some(stage)).collect();
    let aside = stage.join(PREVIOUS);
    let dest = |f: &Path| out.join(f.file_name().unwrap_or_default());
    let mut moved_aside = Vec::new();
    let put_back = |moved: &[PathBuf]| {
        for d in moved {
            let _ = std::fs::rename(aside.join(d.file_name().unwrap_or_default()), d);
        }
    };
    for &f in &files {
        let d = dest(f);
        if d.symlink_metadata().is_ok_and(|m| !m.is_file()) {
            put_back(&moved_aside);
            anyhow::bail!("{} is not a file: the run's file of that name cannot replace it", d.display());
        }
        if d.exists() {
            std::fs::create_dir_all(&aside).with_context(|| format!("creating {}", aside.display()))?;
            if let Err(e) = std::fs::rename(&d, aside.join(d.file_name().unwrap_or_default())) {
                put_back(&moved_aside);
                return Err(anyhow::Error::new(e).context(format!("moving {} aside to replace it", d.display())));
            }
            moved_aside.push(d);
        }
    }
    std::fs::write(stage.join(COMMIT), b"").with_context(|| format!("writing {}", stage.join(COMMIT).display()))?;
    let mut placed: Vec<PathBuf> = Vec::new();
    for &f in &files {
        let d = dest(f);
        if let Err(e) = std::fs::rename(f, &d) {
            // Back to where it was: the new files into the stage, the previous into `out`.
            for p in &placed {
                let _ = std::fs::rename(p, stage.join(p.file_name().unwrap_or_default()));
            }
            put_back(&moved_aside);
            let _ = std::fs::remove_file(stage.join(COMMIT));
            return Err(anyhow::Error::new(e).context(format!("moving {} into place", d.display())));
        }
        placed.push(d);
    }
    Ok(all.iter().map(|f| if f.parent() == Some(stage) { dest(f) } else { f.clone() }).collect())
}

/// Finishes a staging folder's interrupted [`move_into_place`]: forward (the remaining new
/// files into `out`) after its commit mark, back (the previous files into `out`) before it.
fn recover(stage: &Path, out: &Path) {
    let committed = stage.join(COMMIT).exists();
    let from = if committed { stage.to_path_buf() } else { stage.join(PREVIOUS) };
    let Ok(entries) = std::fs::read_dir(&from) else { return };
    for e in entries.flatten() {
        let name = e.file_name();
        if name == PREVIOUS || name == COMMIT || !e.file_type().is_ok_and(|t| t.is_file()) {
            continue;
        }
        let _ = std::fs::rename(e.path(), out.join(&name));
    }
}

/// Removes the staging folders in `out` left by runs that ended without cleaning up (killed,
/// or the machine stopped): those whose process no longer exists (`/proc`; where there is no
/// `/proc`, none is removed), after finishing the final move each may have been in
/// ([`move_into_place`]). Returns the folders removed.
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
        if gone && e.file_type().is_ok_and(|t| t.is_dir()) {
            recover(&e.path(), out);
            if std::fs::remove_dir_all(e.path()).is_ok() {
                removed.push(e.path());
            }
        }
    }
    removed
}
