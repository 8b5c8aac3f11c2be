//! Helpers of the `tedi-sim stream` integration tests (`stream.rs`, `links.rs`).
#![allow(dead_code)]

use std::path::PathBuf;
use tedi_core::rig::Rig;
use tedi_sim::model::BlobBytes;
use tedi_sim::stream::StreamOptions;

pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tedi-sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

pub fn quiet(out: PathBuf, frames: usize) -> StreamOptions {
    StreamOptions { out, frames, progress: false, pictures: false, ..Default::default() }
}

/// A rig and its model, leaked for the tests' `'static` borrows.
pub fn rig(text: &str, blob: &BlobBytes) -> (Rig<'static>, &'static tedi_core::blob::Model<'static>) {
    let blob: &'static BlobBytes = Box::leak(Box::new(match blob {
        BlobBytes::Bundled => BlobBytes::Bundled,
        BlobBytes::File(b) => BlobBytes::File(b.clone()),
    }));
    let model: &'static tedi_core::blob::Model<'static> = Box::leak(Box::new(blob.parse().unwrap()));
    let text: &'static str = Box::leak(text.to_string().into_boxed_str());
    (Rig::parse(text.as_bytes(), model).unwrap(), model)
}

/// A Python (`$ENV`, else `python3`) that imports `modules` (`"pythonosc"`, `"sacn, stupidArtnet"`);
/// without one the test prints `SKIPPED` and passes (`None`), unless `$REQUIRE` is `1` (as
/// `.ci/run` sets it), which fails it.
pub fn python_with(env: &str, require: &str, modules: &str, test: &str) -> Option<String> {
    let py = std::env::var(env).unwrap_or_else(|_| "python3".into());
    let import = format!("import {modules}");
    let ok = std::process::Command::new(&py).args(["-c", &import]).output().is_ok_and(|o| o.status.success());
    if ok {
        return Some(py);
    }
    if std::env::var(require).is_ok_and(|v| v == "1") {
        panic!("{require}=1 but {py} cannot import {modules}");
    }
    println!("SKIPPED {test}: {py} cannot import {modules}");
    None
}

/// A receiver script run by `py` with `args` (stdin piped: closing it tells the script the run
/// is over): the port it prints on its first line, and its other lines, read as they come (a
/// receiver blocked on a full pipe would stop reading its socket, and the kernel would drop
/// what the socket cannot hold), as the thread's result.
pub fn spawn_receiver(py: &str, args: &[&str]) -> (std::process::Child, u16, std::thread::JoinHandle<String>) {
    use std::io::{BufRead, Read};
    let mut child = std::process::Command::new(py)
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut port = String::new();
    out.read_line(&mut port).unwrap();
    let port: u16 = port.trim().parse().unwrap_or_else(|_| panic!("the receiver printed {port:?}"));
    let lines = std::thread::spawn(move || {
        let mut text = String::new();
        out.read_to_string(&mut text).unwrap();
        text
    });
    (child, port, lines)
}
