//! A checkpoint written by an earlier trainer (commit 3ae9cf3: the tensor loss, one thread)
//! resumes in this one, and the resumed steps log the losses that trainer logged for them, to
//! float rounding (the fused loss, the threaded step).

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run(args: &[&str], dir: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_tedi-weights")).args(args).current_dir(dir).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "tedi-weights {args:?}: {text}");
    text
}

fn rows(text: &str) -> Vec<Vec<f64>> {
    text.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect()).collect()
}

#[test]
fn a_checkpoint_of_the_earlier_trainer_resumes_with_its_losses() {
    let fixture = repo().join("weights-tool/tests/fixtures/checkpoint-3ae9cf3");
    let dir = std::env::temp_dir().join(format!("tedi-checkpoint-compat-{}", std::process::id()));
    let (clips, out) = (dir.join("clips"), dir.join("run"));
    std::fs::create_dir_all(&clips).unwrap();
    std::fs::create_dir_all(out.join("checkpoint")).unwrap();
    std::fs::copy(repo().join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh"), clips.join("salsa01.bvh")).unwrap();
    for f in ["model.bpk", "optim.bpk", "ema.safetensors", "state.json"] {
        std::fs::copy(fixture.join("checkpoint").join(f), out.join("checkpoint").join(f)).unwrap();
    }
    let old_log = std::fs::read_to_string(fixture.join("old-log.csv")).unwrap();
    // The log as the earlier run left it at its checkpoint (steps 5 and 10).
    let head: Vec<&str> = old_log.lines().take(3).collect();
    std::fs::write(out.join("log.csv"), head.join("\n") + "\n").unwrap();
    let ds = dir.join("ds.tedids");
    let config = fixture.join("config.json");
    let d = |p: &Path| p.to_str().unwrap().to_string();
    run(&["dataset", "--input", &d(&clips), "--output", &d(&ds), "--val-fraction", "0", "--keep-rest-frames"], &dir);
    let text = run(&["train", "--config", &d(&config), "--dataset", &d(&ds), "--out", &d(&out), "--resume"], &dir);
    assert!(text.contains("resumed at step 10"), "{text}");
    let new = rows(&std::fs::read_to_string(out.join("log.csv")).unwrap());
    let old = rows(&old_log);
    assert_eq!(new.iter().map(|r| r[0]).collect::<Vec<_>>(), [5.0, 10.0, 15.0, 20.0], "one continuous log");
    for (n, o) in new.iter().zip(&old).skip(2) {
        // Columns 2-7: the total and the five terms.
        for c in 2..8 {
            let rel = (n[c] - o[c]).abs() / o[c].abs().max(1e-6);
            assert!(rel < 2e-3, "step {}: column {c} is {} here, {} in the earlier trainer's run", n[0], n[c], o[c]);
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
