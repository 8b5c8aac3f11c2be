//! Host/firmware agreement: the Cortex-M4F firmware under QEMU (`mps2-an386`, semihosting)
//! prints the same JSON lines, bit for bit (frames, decoded poses, servo pulses), as the same
//! firmware logic compiled for the host.
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target. Without them the test prints
//! `SKIPPED` and passes, unless `TEDI_REQUIRE_QEMU=1` (set by `.ci/run`) makes it fail.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

fn skip_or_fail(why: &str) {
    if std::env::var("TEDI_REQUIRE_QEMU").is_ok_and(|v| v == "1") {
        panic!("TEDI_REQUIRE_QEMU=1 but {why}");
    }
    println!("SKIPPED firmware_matches_host: {why}");
}

#[test]
fn firmware_under_qemu_matches_the_host_bit_for_bit() {
    let Some((status, out)) = run_under_qemu("tedi-firmware-example") else { return };
    assert!(status.success(), "firmware exited with {status}:\n{}", &out[out.len().saturating_sub(2000)..]);

    let cfg = tedi_firmware_example::default_config();
    let (r, host) = host_reference(&cfg, &mut tedi_firmware_example::NoBoard);
    let fw: Vec<&str> = out.lines().filter(|l| !l.starts_with("{\"summary\"")).collect();
    let hl: Vec<&str> = host.lines().collect();
    assert_eq!(fw.len(), hl.len(), "line count: firmware {} host {}", fw.len(), hl.len());
    for (i, (a, b)) in fw.iter().zip(&hl).enumerate() {
        assert_eq!(a, b, "line {i} differs");
    }
    let frames = fw.iter().filter(|l| l.starts_with("{\"frame\"")).count();
    let ticks = fw.iter().filter(|l| l.starts_with("{\"tick\"")).count();
    assert_eq!(frames as u32, cfg.frames);
    assert_eq!(ticks as u64, r.ticks);
    let summary = out.lines().find(|l| l.starts_with("{\"summary\"")).expect("summary line");
    // The comparison covers rig-aware sampling: the projection moved joints on both sides.
    assert!(cfg.limits, "the firmware streams with the rig's limits");
    assert!(r.projected_joints > 0, "no clean frame needed projecting: the comparison does not cover it");
    assert_eq!(field(summary, "projected_joints"), r.projected_joints.to_string());
    println!("{frames} frames and {ticks} servo ticks identical on QEMU and the host; {summary}");
}

/// The host build's lines for `cfg` on `board`: what the firmware's must equal.
fn host_reference<B: tedi_firmware_example::Board>(
    cfg: &tedi_firmware_example::Config,
    board: &mut B,
) -> (tedi_firmware_example::Report, String) {
    host_reference_of(&tedi_firmware_example::BLOB.0, cfg, board)
}

/// [`host_reference`] with another blob.
fn host_reference_of<B: tedi_firmware_example::Board>(
    blob: &[u8],
    cfg: &tedi_firmware_example::Config,
    board: &mut B,
) -> (tedi_firmware_example::Report, String) {
    let mut arena = vec![0i16; tedi_core::blob::arena_len_of(blob)];
    let mut host = String::new();
    let r =
        tedi_firmware_example::run(blob, tedi_firmware_example::RIG_JSON, &mut arena, cfg, board, &mut host).unwrap();
    (r, host)
}

/// Runs a firmware ELF under QEMU (icount, semihosting) with a watchdog; `None` (after
/// `skip_or_fail`) where QEMU or the target is missing.
fn run_under_qemu(bin: &str) -> Option<(std::process::ExitStatus, String)> {
    run_built_with(bin, None)
}

/// [`run_under_qemu`], the firmware built for a modelled clock of `mhz` (`TEDI_FW_MHZ`) in a
/// target directory of its own, so the other tests' builds cannot replace the ELF it runs.
fn run_built_with(bin: &str, mhz: Option<u32>) -> Option<(std::process::ExitStatus, String)> {
    let dir = mhz.map(|m| format!("target/firmware-{m}mhz"));
    let env: Vec<(&str, String)> = mhz.map(|m| ("TEDI_FW_MHZ", m.to_string())).into_iter().collect();
    run_firmware(bin, dir.as_deref(), &env, None)
}

/// Builds `bin` with `env` (in `target_dir`, the workspace's target folder when `None`) and
/// runs it under QEMU, `input` written to its first serial port (UART 0, QEMU's stdin).
fn run_firmware(
    bin: &str,
    target_dir: Option<&str>,
    env: &[(&str, String)],
    input: Option<&[u8]>,
) -> Option<(std::process::ExitStatus, String)> {
    if Command::new("qemu-system-arm").arg("--version").output().is_err() {
        skip_or_fail("qemu-system-arm is not installed (apt-get install -y qemu-system-arm)");
        return None;
    }
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let target_dir = root().join(target_dir.unwrap_or("target"));
    let mut build = Command::new(cargo);
    build
        .current_dir(root())
        .args(["build", "--release", "-p", "tedi-firmware-example", "--target", "thumbv7em-none-eabihf"])
        .env("CARGO_TARGET_DIR", &target_dir)
        .env_remove("TEDI_FW_FRAMES")
        .env_remove("TEDI_FW_BLOCK")
        .env_remove("TEDI_FW_MHZ")
        .env_remove("TEDI_FW_COMMANDS")
        .env_remove("TEDI_FW_BLOB")
        .env_remove("TEDI_FW_STYLE")
        .env_remove("TEDI_KERNELS");
    for (k, v) in env {
        build.env(k, v);
    }
    if !build.status().expect("running cargo").success() {
        skip_or_fail("the firmware did not build (rustup target add thumbv7em-none-eabihf)");
        return None;
    }
    let elf = target_dir.join("thumbv7em-none-eabihf/release").join(bin);
    let mut child = Command::new("qemu-system-arm")
        .args(["-cpu", "cortex-m4", "-machine", "mps2-an386", "-nographic"])
        .args(["-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel"])
        .arg(&elf)
        .stdin(if input.is_some() { std::process::Stdio::piped() } else { std::process::Stdio::null() })
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("starting QEMU");
    if let (Some(bytes), Some(mut stdin)) = (input, child.stdin.take()) {
        use std::io::Write;
        stdin.write_all(bytes).expect("writing to QEMU's serial port");
        // Kept open: QEMU reads it as the firmware takes the bytes.
        std::mem::forget(stdin);
    }
    let pid = child.id();
    let watchdog = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(300));
        let _ = Command::new("kill").arg(pid.to_string()).status();
    });
    let out = {
        use std::io::Read;
        let mut s = String::new();
        child.stdout.take().unwrap().read_to_string(&mut s).unwrap();
        s
    };
    let status = child.wait().unwrap();
    drop(watchdog);
    Some((status, out))
}

/// A JSON line without its `ticks` field (the one thing that differs between machines).
fn without_ticks(line: &str) -> String {
    match line.find(",\"ticks\":") {
        Some(i) => format!("{}}}", &line[..i]),
        None => line.to_string(),
    }
}

#[test]
fn kernel_check_under_qemu_matches_the_host() {
    let Some((status, out)) = run_under_qemu("kernel-check") else { return };
    assert!(status.success(), "kernel check exited with {status}:\n{}", &out[out.len().saturating_sub(3000)..]);
    let mut arena = vec![0i16; tedi_firmware_example::ARENA_LEN];
    let mut host = String::new();
    let r = tedi_firmware_example::check_kernels(
        &tedi_firmware_example::BLOB.0,
        &mut arena,
        &mut tedi_firmware_example::NoBoard,
        &mut host,
    )
    .unwrap();
    assert_eq!((r.mismatches, r.saturation_differences), (0, 0), "portable kernels against the reference");
    let fw: Vec<String> = out.lines().filter(|l| l.starts_with("{\"layer\"")).map(without_ticks).collect();
    let hl: Vec<String> = host.lines().map(without_ticks).collect();
    assert_eq!(fw.len(), r.layers + 1, "layers checked on the part, then the posterior");
    assert_eq!(r.layers, 33, "every conv and norm of the default blob");
    let post = fw.last().expect("the posterior's line");
    assert!(post.contains("\"kind\":\"posterior\""), "{post}");
    assert!(!post.contains("\"saturations\":[0,0]"), "the posterior's check clamps in places: {post}");
    for (a, b) in fw.iter().zip(&hl) {
        assert!(a.contains("\"mismatches\":0,"), "assembly kernels against the reference: {a}");
        // Same outputs (CRC), same clamp counts, on the part's assembly and the host's portable code.
        assert_eq!(a, b);
    }
    let summary = out.lines().find(|l| l.starts_with("{\"summary\"")).expect("summary line");
    assert!(summary.contains("\"kernels\":\"armv7e-m dsp\""), "the part ran the assembly kernels: {summary}");
    println!("{} layers bit-exact on QEMU (assembly) and the host (portable); {summary}", fw.len());
}

/// A field of the real-time summary line.
fn field<'a>(line: &'a str, name: &str) -> &'a str {
    let at = line.find(&format!("\"{name}\":")).unwrap_or_else(|| panic!("no {name} in {line}")) + name.len() + 3;
    line[at..].split([',', '}']).next().unwrap().trim_matches('"')
}

/// The real-time firmware: servo ticks from the SysTick interrupt, passes in thread mode ahead
/// of them. At the modelled 180 MHz (one instruction per cycle) no tick is late and the ticks
/// played are the host's, pulse for pulse; at 100 MHz the passes cannot keep up, and the late
/// ticks are counted (the ticks are delayed, not lost: the same pulses still play).
#[test]
fn realtime_firmware_plays_every_tick_on_time_at_180_mhz() {
    let host = Command::new(env!("CARGO"))
        .current_dir(root())
        .args(["run", "--release", "-q", "-p", "tedi-firmware-example", "--bin", "realtime"])
        .env_remove("TEDI_FW_FRAMES")
        .env_remove("TEDI_FW_BLOCK")
        .output()
        .expect("running the host build");
    assert!(host.status.success());
    let host = String::from_utf8(host.stdout).unwrap();
    let Some((status, out)) = run_built_with("realtime", Some(180)) else { return };
    assert!(status.success(), "real-time firmware exited with {status}:\n{out}");
    let line = out.lines().find(|l| l.starts_with("{\"realtime\"")).expect("summary line");
    let n = |name: &str| field(line, name).parse::<u64>().unwrap();
    assert_eq!(n("mhz"), 180);
    assert_eq!(field(line, "pulses_hash"), field(&host, "pulses_hash"), "the ticks played are the host's");
    assert_eq!(n("ticks"), field(&host, "ticks").parse::<u64>().unwrap());
    assert_eq!(n("played"), n("ticks"));
    assert_eq!(n("late_ticks"), 0, "a tick was late at 180 MHz: {line}");
    assert!(n("min_queued") >= 1, "no slack left while playing: {line}");
    // The period the interrupt ran at is the rig's (50 Hz), within 1%.
    assert!((19_800..=20_200).contains(&n("tick_period_us")), "{line}");
    let busy = n("busy_permille");
    assert!((500..1000).contains(&busy), "the thread idles part of each period: {line}");

    let Some((status, slow)) = run_built_with("realtime", Some(100)) else { return };
    assert!(status.success(), "{slow}");
    let slow = slow.lines().find(|l| l.starts_with("{\"realtime\"")).expect("summary line");
    let s = |name: &str| field(slow, name).parse::<u64>().unwrap();
    assert!(s("late_ticks") > 0 && s("worst_late_us") >= 20_000, "100 MHz cannot keep up: {slow}");
    assert_eq!(field(slow, "pulses_hash"), field(&host, "pulses_hash"), "late ticks are delayed, not lost");
    println!("180 MHz: {line}\n100 MHz: {slow}");
}

/// A host board whose UART input is a script.
struct ScriptBoard<'a>(std::slice::Iter<'a, u8>);

impl tedi_firmware_example::Board for ScriptBoard<'_> {
    type Error = ();
    fn set_pulses(&mut self, _: &tedi_core::rig::Rig, _: &[u16]) -> Result<(), ()> {
        Ok(())
    }
    fn now(&mut self) -> u64 {
        0
    }
    fn read_byte(&mut self, _: bool) -> Option<u8> {
        self.0.next().copied()
    }
}

/// Live commands over the firmware's UART: a timed script (each line's `frame` is when it is
/// issued) written to QEMU's first serial port; the firmware's frame, tick and answer lines
/// equal the host's, given the same script, line for line (a look, a joints guide, a path, a
/// gaze and a track point (the attention overlay), home and resume, a refused command, a
/// malformed line).
#[test]
fn firmware_takes_timed_commands_over_its_uart_like_the_host() {
    let script = concat!(
        "{\"frame\":4,\"cmd\":\"look\",\"yaw\":35,\"pitch\":-10,\"hold\":30}\n",
        "{\"frame\":5,\"cmd\":\"look\",\"yaw\":10,\"at\":1}\n",
        "{\"frame\":6,\"cmd\":\"guide\",\"joints\":[{\"joint\":\"rShldr\",\"z\":60}],\"hold\":20}\n",
        "{\"frame\":8,\"cmd\":\"path\",\"points\":[[0,0.6],[0.4,1]],\"speed\":0.8}\n",
        "{\"frame\":18,\"cmd\":\"gaze\",\"x\":1,\"y\":1.5,\"z\":2,\"hold\":8}\n",
        "{\"frame\":24,\"cmd\":\"track\",\"x\":-1,\"y\":1.2,\"z\":2,\"hold\":4}\n",
        "not a command\n",
        "{\"frame\":30,\"cmd\":\"home\"}\n",
        "{\"frame\":40,\"cmd\":\"resume\"}\n",
        "{\"frame\":42,\"cmd\":\"status\"}\n",
    );
    // The default build (48 frames), shared with the plain comparison: no build of its own.
    let Some((status, out)) = run_firmware("tedi-firmware-example", None, &[], Some(script.as_bytes())) else {
        return;
    };
    let frames = tedi_firmware_example::default_config().frames;
    assert!(status.success(), "firmware exited with {status}:\n{}", &out[out.len().saturating_sub(2000)..]);
    // The host, the same script as its board's input.
    let cfg = tedi_firmware_example::default_config();
    let (r, host) = host_reference(&cfg, &mut ScriptBoard(script.as_bytes().iter()));
    let fw: Vec<&str> = out.lines().filter(|l| !l.starts_with("{\"summary\"")).collect();
    let hl: Vec<&str> = host.lines().collect();
    let answers: Vec<&&str> = fw.iter().filter(|l| l.starts_with("{\"ok\"") || l.starts_with("{\"error\"")).collect();
    println!("firmware answers: {answers:#?}");
    assert_eq!(answers.len(), 10, "one answer a line");
    // The line without a frame is answered before frame 0, the others at their frames.
    assert_eq!(*answers[0], "{\"error\":\"not a JSON object of a command\"}");
    assert!(answers[1].starts_with("{\"ok\":\"look\"") && answers[1].contains("\"yaw\":35.0"), "{}", answers[1]);
    assert!(answers[2].contains("protected blocks"), "{}", answers[2]);
    assert!(answers[3].starts_with("{\"ok\":\"guide\""), "{}", answers[3]);
    assert!(answers[4].starts_with("{\"ok\":\"path\""), "{}", answers[4]);
    assert!(answers[5].starts_with("{\"ok\":\"gaze\""), "{}", answers[5]);
    assert!(answers[6].starts_with("{\"ok\":\"track\""), "{}", answers[6]);
    assert!(answers[7].starts_with("{\"ok\":\"home\""), "{}", answers[7]);
    assert!(answers[9].contains("\"mode\":\"streaming\""), "{}", answers[9]);
    assert_eq!(fw.len(), hl.len(), "line count: firmware {} host {}", fw.len(), hl.len());
    for (i, (a, b)) in fw.iter().zip(&hl).enumerate() {
        assert_eq!(a, b, "line {i} differs");
    }
    assert_eq!(r.frames, frames);
    println!("{} lines identical on QEMU and the host with 10 commands", fw.len());
}

/// The styled model (`models/styles/model.tedi`, `TEDI_FW_BLOB`) on the part: `style` commands
/// over the UART switch and blend its styles, and every frame, tick and answer line equals the
/// host's (the styled FiLM rows through the `QADD16` kernel on the part, the portable loop on
/// the host).
#[test]
fn styled_firmware_switches_styles_over_its_uart_like_the_host() {
    let script = concat!(
        "{\"frame\":2,\"cmd\":\"style\",\"name\":\"walk\",\"fade\":12}\n",
        "{\"frame\":3,\"cmd\":\"style\",\"name\":\"disco\"}\n",
        "{\"frame\":20,\"cmd\":\"style\",\"name\":\"athletic\",\"strength\":1.5,\"fade\":0}\n",
        "{\"frame\":30,\"cmd\":\"status\"}\n",
    );
    let env = [("TEDI_FW_BLOB", "models/styles/model.tedi".to_string())];
    let Some((status, out)) =
        run_firmware("tedi-firmware-example", Some("target/firmware-styled"), &env, Some(script.as_bytes()))
    else {
        return;
    };
    assert!(status.success(), "firmware exited with {status}:\n{}", &out[out.len().saturating_sub(2000)..]);
    let aligned = tedi_core::blob_write::AlignedBlob::new(include_bytes!("../../models/styles/model.tedi"));
    let cfg = tedi_firmware_example::default_config();
    let (_, host) = host_reference_of(aligned.bytes(), &cfg, &mut ScriptBoard(script.as_bytes().iter()));
    let fw: Vec<&str> = out.lines().filter(|l| !l.starts_with("{\"summary\"")).collect();
    let hl: Vec<&str> = host.lines().collect();
    let answers: Vec<&&str> = fw.iter().filter(|l| l.starts_with("{\"ok\"") || l.starts_with("{\"error\"")).collect();
    println!("firmware answers: {answers:#?}");
    assert_eq!(answers.len(), 4, "one answer a line");
    assert!(answers[0].starts_with("{\"ok\":\"style\""), "{}", answers[0]);
    assert!(answers[1].contains("no style named 'disco'; this model has: any,"), "{}", answers[1]);
    assert!(answers[3].contains("\"style\":\"athletic\""), "{}", answers[3]);
    assert_eq!(fw.len(), hl.len(), "line count: firmware {} host {}", fw.len(), hl.len());
    for (i, (a, b)) in fw.iter().zip(&hl).enumerate() {
        assert_eq!(a, b, "line {i} differs");
    }
    // The style commands changed the stream: its frames differ from an unstyled run's.
    let (_, plain) = host_reference_of(aligned.bytes(), &cfg, &mut tedi_firmware_example::NoBoard);
    let frames = |t: &str| t.lines().filter(|l| l.starts_with("{\"frame\"")).map(String::from).collect::<Vec<_>>();
    assert_ne!(frames(&host), frames(&plain), "the style commands changed nothing");
    println!("{} lines identical on QEMU and the host with 3 style commands", fw.len());
}
