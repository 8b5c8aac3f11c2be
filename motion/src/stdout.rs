//! A closed stdout for the command-line tools. Rust ignores SIGPIPE, so `println!` panics
//! ("failed printing to stdout: Broken pipe") when the reader has gone, as in
//! `tedi-weights inspect ... | head`. [`exit_quietly_when_stdout_closes`] makes that panic end
//! the program with status 0 and no message instead: the reader has all it asked for. The
//! library code keeps `println!`, so test harnesses still capture its output; every other
//! panic is reported as before.

/// Installs the panic hook; call it first thing in `main`.
pub fn exit_quietly_when_stdout_closes() {
    let report = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if is_closed_stdout(info.payload()) {
            std::process::exit(0);
        }
        report(info)
    }));
}

/// Whether a panic payload is std's message for a write to a stdout whose reader is gone
/// (EPIPE is error 32 on Linux and macOS).
fn is_closed_stdout(payload: &(dyn std::any::Any + Send)) -> bool {
    let text = payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied())
        .unwrap_or("");
    text.starts_with("failed printing to stdout") && (text.contains("Broken pipe") || text.contains("os error 32"))
}

#[cfg(test)]
mod tests {
    use super::is_closed_stdout;

    #[test]
    fn only_a_closed_stdout_counts() {
        let pipe = String::from("failed printing to stdout: Broken pipe (os error 32)");
        assert!(is_closed_stdout(&pipe));
        assert!(!is_closed_stdout(&String::from("failed printing to stdout: No space left on device (os error 28)")));
        assert!(!is_closed_stdout(&"index out of bounds: Broken pipe"));
        assert!(!is_closed_stdout(&42u8));
    }
}
