//! The documents name files that exist: every repository path written in backticks in the
//! user-facing documents resolves (from the document's folder or the repository root), so a
//! rename that forgets a document fails here. And the README stays a manual: under 12 KB,
//! starting with the set-up commands.

use std::path::{Path, PathBuf};

const DOCUMENTS: &[&str] = &[
    "README.md",
    "ARCHITECTURE.md",
    "BENCHMARKS.md",
    "weights-tool/README.md",
    "motion/README.md",
    "firmware-example/README.md",
    "rigs/README.md",
    "core/COMMANDS.md",
    "research/README.md",
    "research/skating/README.md",
    "models/default/README.md",
    "boards/nucleo-f429zi/README.md",
    "boards/pico2/README.md",
    "tests/clients/README.md",
];

/// Paths outside the repository or made by running something (`out/`, `runs/`, the shared
/// data), which a fresh clone does not have.
const NOT_IN_THE_TREE: &[&str] = &["../", "out/", "runs/", "/", "data/cmu-", "data/bandai-", "target/"];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Backticked spans of `text` that look like a path in the tree: a relative path with at
/// least one `/` or a file name with a known extension, no spaces, placeholders or globs.
fn named_paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        for (i, span) in line.split('`').enumerate() {
            if i % 2 == 0 || span.is_empty() || span.contains(char::is_whitespace) {
                continue;
            }
            let looks_like_file = [".rs", ".md", ".json", ".py", ".sh", ".tedi", ".csv", ".png", ".txt"]
                .iter()
                .any(|e| span.ends_with(e));
            let is_path = span.contains('/') || looks_like_file;
            let placeholder = span.chars().any(|c| "*<>{}[]|@=:$,()".contains(c))
                || span.contains("NAME")
                || span.contains("...")
                || span
                    .split('/')
                    .any(|part| part.chars().all(|c| c.is_ascii_uppercase() || c == '_') && !part.is_empty());
            if is_path && !placeholder && !NOT_IN_THE_TREE.iter().any(|p| span.starts_with(p)) {
                out.push(span.to_string());
            }
        }
    }
    out
}

#[test]
fn every_path_the_documents_name_exists() {
    let root = root();
    let mut missing = Vec::new();
    let mut checked = 0;
    for doc in DOCUMENTS {
        let path = root.join(doc);
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let dir = path.parent().unwrap_or(&root).to_path_buf();
        for name in named_paths(&text) {
            checked += 1;
            // A bare file name (`config.json`) may be a file of a folder the text describes;
            // only names with a folder part must resolve.
            if name.contains('/') && !dir.join(&name).exists() && !root.join(&name).exists() {
                missing.push(format!("{doc}: `{name}`"));
            }
        }
    }
    assert!(checked > 100, "only {checked} paths found: the scan is broken");
    assert!(missing.is_empty(), "paths named in the documents that do not exist:\n{}", missing.join("\n"));
}

#[test]
fn the_readme_is_a_manual_that_starts_with_the_set_up() {
    let text = std::fs::read_to_string(root().join("README.md")).unwrap();
    assert!(text.len() <= 12 * 1024, "README.md is {} bytes; the manual's budget is 12 KiB", text.len());
    let first_block = text.split("```sh").nth(1).and_then(|b| b.split("```").next()).unwrap_or("");
    let commands: Vec<&str> =
        first_block.lines().filter(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#')).collect();
    assert_eq!(
        commands,
        ["cargo run --release -p tedi-host-sim -- stream out", "cargo test --workspace"],
        "the README's first commands are the set-up"
    );
}

#[test]
fn the_scan_finds_paths_and_skips_placeholders() {
    let text = "see `core/src/blob.rs`, `out/stream.bvh`, `research/configs/NAME.json`, `--frames`, \
                `a b/c`, `models/*/eval`, `config.json`\n```sh\n`not/in/code.rs`\n```\n";
    assert_eq!(named_paths(text), ["core/src/blob.rs", "config.json"]);
}
