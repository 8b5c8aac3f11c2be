//! Helpers shared by the cross-crate integration tests.

use std::path::PathBuf;

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The committed CMU fixtures.
pub fn fixtures() -> PathBuf {
    repo_root().join("data/fixtures/cmu")
}

/// `../shared/data` next to the repository, or `None` (with the reason printed) when absent,
/// so tests that need the full data sets skip instead of failing on a fresh clone.
pub fn shared_data(test: &str) -> Option<PathBuf> {
    let dir =
        std::env::var_os("TEDI_SHARED_DATA").map(PathBuf::from).unwrap_or_else(|| repo_root().join("../shared/data"));
    if dir.join("cmu-dance").is_dir() {
        Some(dir)
    } else {
        println!(
            "SKIPPED {test}: needs the motion-capture sets at {} (set TEDI_SHARED_DATA to override)",
            dir.display()
        );
        None
    }
}
