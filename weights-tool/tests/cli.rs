//! The command-line tool as a user pipes it.

use std::path::PathBuf;
use std::process::Command;

/// `tedi-weights inspect ... | head` closes the pipe before the tool writes: the tool ends
/// quietly with status 0 instead of panicking.
#[test]
fn a_closed_stdout_ends_the_tool_quietly() {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let inspect = || {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_tedi-weights"));
        cmd.args(["inspect", "--config"]).arg(repo.join("models/default/config.json"));
        cmd
    };
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = inspect().stdout(writer).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "status {:?}, stderr: {stderr}", out.status);
    assert!(stderr.is_empty(), "stderr: {stderr}");
    // The same command with a reader prints its report.
    let out = inspect().output().unwrap();
    assert!(out.status.success() && String::from_utf8_lossy(&out.stdout).contains("parameters"));
}

/// `train --device` takes cpu, cuda, cuda:N or wgpu; a GPU device this build has no backend for
/// is refused with the feature to build with, before the run folder is made.
#[test]
fn a_training_device_without_its_backend_is_refused_before_anything_is_written() {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::env::temp_dir().join(format!("tedi-device-{}", std::process::id()));
    let train = |device: &str| {
        Command::new(env!("CARGO_BIN_EXE_tedi-weights"))
            .args(["train", "--config"])
            .arg(repo.join("models/default/config.json"))
            .args(["--dataset", "no-such.tedids", "--out"])
            .arg(&out)
            .args(["--device", device])
            .output()
            .unwrap()
    };
    let bad = train("tpu");
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected cpu, cuda, cuda:N or wgpu"));
    for (device, feature, built) in
        [("cuda:1", "cuda", cfg!(feature = "cuda")), ("wgpu", "wgpu", cfg!(feature = "wgpu"))]
    {
        if built {
            continue;
        }
        let r = train(device);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(&format!("--features {feature}")), "{err}");
        assert!(!out.exists(), "a refused run made {}", out.display());
    }
    // The CPU device goes on to read the dataset (and names it when it is missing).
    let cpu = train("cpu");
    assert!(String::from_utf8_lossy(&cpu.stderr).contains("no-such.tedids"));
    let _ = std::fs::remove_dir_all(&out);
}
