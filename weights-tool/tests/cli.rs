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
