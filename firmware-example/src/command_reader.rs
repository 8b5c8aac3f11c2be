//! The command side of [`crate::stream`]: a port that bytes come from and answers go to, and
//! the reader that assembles lines from it and issues each at once or, with a `frame` still to
//! come, when that output frame comes.

/// Where [`crate::stream`] reads live commands (`tedi_core::live`, one JSON object a line) and
/// writes their answers.
pub trait CommandPort {
    /// The next byte received, if any ([`crate::Board::read_byte`]).
    fn read_byte(&mut self, in_line: bool) -> Option<u8>;
    /// One answer line, newline included.
    fn answer(&mut self, line: &str);
}

/// Commands a stream keeps waiting for their `frame`.
pub const MAX_QUEUED_COMMANDS: usize = 8;
/// The longest command line kept whole while it waits for its frame.
pub const MAX_QUEUED_LINE: usize = 256;
/// Empty reads [`crate::stream`] waits at start for a command script to begin ([`crate::Board::read_byte`]
/// of the QEMU board: about 50,000 instructions each, so about 100 M in all).
pub const BOOT_WAIT_READS: u32 = 2000;
/// Empty reads in a row that end the script read at start.
pub const QUIET_READS: u32 = 50;

/// The command side of [`crate::stream`]: assembles lines from the port, issues each at once or,
/// with a `frame` still to come, when that output frame comes.
pub(crate) struct CommandReader {
    line: heapless::Vec<u8, { tedi_core::live::MAX_LINE }>,
    overflow: bool,
    queued: heapless::Vec<(u64, heapless::Vec<u8, MAX_QUEUED_LINE>), MAX_QUEUED_COMMANDS>,
}

impl CommandReader {
    pub(crate) fn new() -> Self {
        CommandReader { line: heapless::Vec::new(), overflow: false, queued: heapless::Vec::new() }
    }

    /// At start: waits up to [`BOOT_WAIT_READS`] empty reads for input, then takes lines
    /// until [`QUIET_READS`] empty reads in a row, so a script sent before the stream starts
    /// is all in before frame 0 (the frames its lines name are then met wherever it runs). With
    /// [`MAX_QUEUED_COMMANDS`] waiting, the rest is left in the port until one is issued.
    pub(crate) fn preload(&mut self, port: &mut dyn CommandPort, mut issue: impl FnMut(&str, &mut dyn CommandPort)) {
        let (mut empty, mut seen) = (0u32, false);
        while empty < if seen { QUIET_READS } else { BOOT_WAIT_READS } && !self.full() {
            match port.read_byte(!self.line.is_empty()) {
                Some(b) => {
                    self.take(b, 0, port, &mut issue);
                    (empty, seen) = (0, true);
                }
                None => empty += 1,
            }
        }
    }

    /// One byte: a complete line is issued, or kept until its frame.
    fn take(
        &mut self,
        b: u8,
        frame: u64,
        port: &mut dyn CommandPort,
        issue: &mut impl FnMut(&str, &mut dyn CommandPort),
    ) {
        match b {
            b'\n' => {
                if self.overflow {
                    port.answer("{\"error\":\"line longer than 1024 bytes\"}\n");
                } else if let Ok(text) = core::str::from_utf8(&self.line) {
                    let text = text.trim();
                    match tedi_core::live::parse(text).map(|p| p.frame) {
                        Ok(Some(f)) if f > frame => {
                            let mut kept = heapless::Vec::new();
                            let full = kept.extend_from_slice(text.as_bytes()).is_err()
                                || self.queued.push((f, kept)).is_err();
                            if full {
                                port.answer(
                                    "{\"error\":\"too many commands waiting for their frame (8 of 256 bytes at most)\"}\n",
                                );
                            }
                        }
                        _ if !text.is_empty() => issue(text, port),
                        _ => {}
                    }
                } else {
                    port.answer("{\"error\":\"the line is not UTF-8\"}\n");
                }
                self.line.clear();
                self.overflow = false;
            }
            b'\r' => {}
            _ => self.overflow |= self.line.push(b).is_err(),
        }
    }

    /// Whether no more lines are read for now: the queue is full, between lines.
    fn full(&self) -> bool {
        self.line.is_empty() && self.queued.is_full()
    }

    /// Reads what has arrived and issues what is due before output frame `frame`. A full queue
    /// is not read past: the port holds the rest (the sender waits), nothing is dropped.
    pub(crate) fn poll(
        &mut self,
        frame: u64,
        port: &mut dyn CommandPort,
        mut issue: impl FnMut(&str, &mut dyn CommandPort),
    ) {
        self.issue_due(frame, port, &mut issue);
        while !self.full() {
            let Some(b) = port.read_byte(!self.line.is_empty()) else { break };
            self.take(b, frame, port, &mut issue);
            if self.full() {
                self.issue_due(frame, port, &mut issue);
            }
        }
    }

    /// The queued lines due before output frame `frame`.
    fn issue_due(
        &mut self,
        frame: u64,
        port: &mut dyn CommandPort,
        issue: &mut impl FnMut(&str, &mut dyn CommandPort),
    ) {
        // Due ones in frame order, those of one frame in arrival order.
        while let Some(i) = self
            .queued
            .iter()
            .enumerate()
            .filter(|(_, (f, _))| *f <= frame)
            .min_by_key(|(_, (f, _))| *f)
            .map(|(i, _)| i)
        {
            let (_, text) = self.queued.remove(i);
            if let Ok(t) = core::str::from_utf8(&text) {
                issue(t, port);
            }
        }
    }
}
