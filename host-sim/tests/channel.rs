//! The live command channel as a hostile crowd uses it (`tedi-sim stream --commands
//! tcp:127.0.0.1:0`, no `--realtime`): eight clients at once, one silent, one sending bytes
//! that are not UTF-8 and a 64 MB line, one sending 30 lines a second, one a burst of 10,000
//! lines; every line answered, in order, on its own socket.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn connect(port: u16) -> (TcpStream, BufReader<TcpStream>) {
    let c = TcpStream::connect(("127.0.0.1", port)).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let r = BufReader::new(c.try_clone().unwrap());
    (c, r)
}

fn answer(r: &mut BufReader<TcpStream>) -> String {
    let mut line = String::new();
    assert!(r.read_line(&mut line).unwrap() > 0, "the channel closed");
    line.trim_end().to_string()
}

/// The child's peak resident memory (kB).
fn peak_kb(pid: u32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    s.lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches(" kB").parse().ok())
        .unwrap_or(0)
}

#[test]
fn eight_clients_at_once_are_each_answered_in_order_whatever_the_others_send() {
    let dir = std::env::temp_dir().join(format!("tedi-sim-channel-{}", std::process::id()));
    let mut child = Command::new(env!("CARGO_BIN_EXE_tedi-sim"))
        .args(["stream", dir.to_str().unwrap(), "--frames", "330", "--gif-seconds", "1"])
        .args(["--commands", "tcp:127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The address it listens on, port 0 resolved, on stderr before anything streams.
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut first = String::new();
    err.read_line(&mut first).unwrap();
    let port: u16 = first
        .trim()
        .strip_prefix("listening for commands on tcp:127.0.0.1:")
        .unwrap_or_else(|| panic!("stderr: {first}"))
        .parse()
        .unwrap();
    assert_ne!(port, 0);
    std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::sink()));
    let t0 = Instant::now();

    // A client that never sends (it must block nobody), held open to the end.
    let silent = connect(port);

    // Garbage: a line that is not UTF-8, a 64 MB line, a line that is not JSON, then a command.
    let (mut g, mut gr) = connect(port);
    g.write_all(b"\xff\xfe{\"cmd\":\"status\"}\n").unwrap();
    let big = vec![b'x'; 64 << 20];
    g.write_all(&big).unwrap();
    g.write_all(b"\nnot json\n{\"cmd\":\"status\"}\n").unwrap();
    let garbage: Vec<String> = (0..4).map(|_| answer(&mut gr)).collect();
    assert!(garbage[0].contains("not UTF-8 text (byte 1 is not valid)"), "{garbage:?}");
    assert!(garbage[1].contains("line longer than 1024 bytes"), "{garbage:?}");
    assert_eq!(garbage[2], "{\"error\":\"not a JSON object of a command\"}");
    assert!(garbage[3].starts_with("{\"ok\":\"status\""), "{garbage:?}");
    // The 64 MB line was never held: the whole program stays far below it.
    let peak = peak_kb(child.id());
    assert!(peak > 0 && peak < 48 * 1024, "peak resident memory {peak} kB");

    // A burst of 10,000 lines from one client, and four polite clients beside it.
    let flood = std::thread::spawn(move || {
        let (mut c, mut r) = connect(port);
        let text: String = (0..10_000).map(|i| format!("{{\"cmd\":\"c{i}\"}}\n")).collect();
        let writer = {
            let mut c2 = c.try_clone().unwrap();
            std::thread::spawn(move || c2.write_all(text.as_bytes()).unwrap())
        };
        for i in 0..10_000 {
            let a = answer(&mut r);
            assert_eq!(a, format!("{{\"error\":\"unknown command 'c{i}'\"}}"), "answer {i}");
        }
        writer.join().unwrap();
        c.flush().unwrap();
    });
    let polite: Vec<_> = (0..4)
        .map(|k| {
            std::thread::spawn(move || {
                let (mut c, mut r) = connect(port);
                for s in 0..5 {
                    writeln!(c, "{{\"cmd\":\"seed\",\"value\":{}}}", 100 * k + s).unwrap();
                    let a = answer(&mut r);
                    assert!(a.starts_with("{\"ok\":\"seed\""), "client {k}: {a}");
                }
            })
        })
        .collect();
    // Thirty lines a second for two seconds, each answered within a few frames though the
    // flood is being served.
    let (mut t, mut tr) = connect(port);
    let mut worst = Duration::ZERO;
    for _ in 0..60 {
        let sent = Instant::now();
        writeln!(t, "{{\"cmd\":\"status\"}}").unwrap();
        assert!(answer(&mut tr).starts_with("{\"ok\":\"status\""));
        worst = worst.max(sent.elapsed());
        std::thread::sleep(Duration::from_millis(33).saturating_sub(sent.elapsed()));
    }
    assert!(worst < Duration::from_millis(300), "slowest answer {worst:?}");
    for p in polite {
        p.join().unwrap();
    }
    flood.join().unwrap();
    // Paced in real time without --realtime: 330 frames take 11 s.
    let status = child.wait().unwrap();
    assert!(status.success());
    assert!(t0.elapsed() > Duration::from_secs(9), "{:?}", t0.elapsed());
    let mut out = String::new();
    child.stdout.take().unwrap().read_to_string(&mut out).unwrap();
    assert!(out.contains("streamed 330 frames"), "{out}");
    drop(silent);
    let _ = std::fs::remove_dir_all(dir);
}
