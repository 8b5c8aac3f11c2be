//! The live command channel's two safeguards: a line reader that never buffers more than a
//! command line (a longer line is cut off as it is read, and a line that is not UTF-8 is one
//! bad line, not the end of the channel), and an inbox that keeps each sender's lines in order
//! and serves the senders in turn, so a flooding client cannot starve the others or the stream.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, ErrorKind, Read};
use std::sync::{Condvar, Mutex};

/// The longest command line read, in bytes (its line ending excluded). A longer line is
/// refused; only its first bytes are ever held.
pub const MAX_LINE_BYTES: usize = 1024;
/// Lines issued before one output frame at most; the rest wait for the next frames, in order.
pub const MAX_LINES_PER_FRAME: usize = 64;
/// Lines one sender may have waiting. A TCP client or stdin past it is not read further until
/// the stream catches up (the socket's own flow control holds the client); an OSC sender's
/// further messages are answered "busy".
pub const MAX_WAITING: usize = 256;

/// Reads `r` line by line until its end or until `each` returns false. A line is `Ok(text)`
/// (its `\n` or `\r\n` removed) or `Err(refusal)`: longer than [`MAX_LINE_BYTES`] or not
/// UTF-8. A read error ends the channel as its end does.
pub fn read_lines<R: Read>(r: R, mut each: impl FnMut(Result<String, String>) -> bool) {
    let mut r = BufReader::new(r);
    let mut line: Vec<u8> = Vec::with_capacity(MAX_LINE_BYTES);
    let mut cut = false;
    loop {
        let buf = match r.fill_buf() {
            Ok(b) => b,
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            Err(_) => return,
        };
        if buf.is_empty() {
            if !line.is_empty() || cut {
                each(finish(&line, cut));
            }
            return;
        }
        let end = buf.iter().position(|&b| b == b'\n');
        let chunk = &buf[..end.unwrap_or(buf.len())];
        let room = MAX_LINE_BYTES + 1 - line.len().min(MAX_LINE_BYTES + 1);
        // One byte past the cap is kept so a `\r` before the `\n` can still be told apart.
        line.extend_from_slice(&chunk[..chunk.len().min(room)]);
        cut |= chunk.len() > room;
        let used = end.map_or(buf.len(), |i| i + 1);
        r.consume(used);
        if end.is_some() {
            if !each(finish(&line, cut)) {
                return;
            }
            line.clear();
            cut = false;
        }
    }
}

fn finish(line: &[u8], cut: bool) -> Result<String, String> {
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    if cut || line.len() > MAX_LINE_BYTES {
        return Err(format!("line longer than {MAX_LINE_BYTES} bytes: refused, not read further"));
    }
    std::str::from_utf8(line)
        .map(str::to_string)
        .map_err(|e| format!("line is not UTF-8 text (byte {} is not valid): refused", e.valid_up_to() + 1))
}

/// Each sender's waiting items in order, served in turn.
pub struct Inbox<T> {
    state: Mutex<State<T>>,
    room: Condvar,
}

struct State<T> {
    /// `(sender, its items, whether it has hung up)`.
    queues: Vec<(u64, VecDeque<Vec<T>>, bool)>,
    /// Where the next turn starts.
    turn: usize,
    closed: bool,
}

/// Why [`Inbox::try_push`] took nothing.
#[derive(Debug, PartialEq, Eq)]
pub enum Refused {
    /// [`MAX_WAITING`] lines of this sender's wait.
    Busy,
    /// The stream is gone.
    Closed,
}

impl<T> Default for Inbox<T> {
    fn default() -> Self {
        Inbox { state: Mutex::new(State { queues: Vec::new(), turn: 0, closed: false }), room: Condvar::new() }
    }
}

impl<T> Inbox<T> {
    fn lock(&self) -> std::sync::MutexGuard<'_, State<T>> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Queues a group of items (one line, or an OSC bundle's messages, issued together) from
    /// `sender`, waiting while that sender has [`MAX_WAITING`] lines waiting. False when the
    /// stream is gone.
    pub fn push(&self, sender: u64, group: Vec<T>) -> bool {
        let mut s = self.lock();
        loop {
            if s.closed {
                return false;
            }
            if waiting(&s, sender) < MAX_WAITING {
                break;
            }
            s = self.room.wait(s).unwrap_or_else(|e| e.into_inner());
        }
        queue_of(&mut s, sender).push_back(group);
        true
    }

    /// [`Inbox::push`] that does not wait: a sender with [`MAX_WAITING`] lines waiting is busy.
    pub fn try_push(&self, sender: u64, group: Vec<T>) -> Result<(), (Refused, Vec<T>)> {
        let mut s = self.lock();
        if s.closed {
            return Err((Refused::Closed, group));
        }
        if waiting(&s, sender) >= MAX_WAITING {
            return Err((Refused::Busy, group));
        }
        queue_of(&mut s, sender).push_back(group);
        Ok(())
    }

    /// The sender sends no more; its waiting items are still served.
    pub fn hang_up(&self, sender: u64) {
        let mut s = self.lock();
        if let Some(q) = s.queues.iter_mut().find(|q| q.0 == sender) {
            q.2 = true;
        }
        s.queues.retain(|q| !(q.2 && q.1.is_empty()));
    }

    /// Up to `max` items (whole groups; at least one group when any waits), one group per
    /// sender in turn, each sender's in the order it sent them.
    pub fn take(&self, max: usize) -> Vec<T> {
        let mut s = self.lock();
        let mut out = Vec::new();
        let mut idle = 0;
        while !s.queues.is_empty() && idle < s.queues.len() {
            let i = s.turn % s.queues.len();
            s.turn = i + 1;
            let fits = s.queues[i].1.front().is_some_and(|g| out.is_empty() || out.len() + g.len() <= max);
            match s.queues[i].1.pop_front() {
                Some(g) if fits => {
                    out.extend(g);
                    idle = 0;
                }
                Some(g) => {
                    // Its turn is kept for the next frame.
                    s.queues[i].1.push_front(g);
                    s.turn = i;
                    break;
                }
                None => idle += 1,
            }
            if out.len() >= max {
                break;
            }
        }
        s.queues.retain(|q| !(q.2 && q.1.is_empty()));
        drop(s);
        self.room.notify_all();
        out
    }

    /// The stream is gone: senders stop.
    pub fn close(&self) {
        self.lock().closed = true;
        self.room.notify_all();
    }
}

fn waiting<T>(s: &State<T>, sender: u64) -> usize {
    s.queues.iter().find(|q| q.0 == sender).map_or(0, |q| q.1.iter().map(Vec::len).sum())
}

fn queue_of<T>(s: &mut State<T>, sender: u64) -> &mut VecDeque<Vec<T>> {
    let i = match s.queues.iter().position(|q| q.0 == sender) {
        Some(i) => i,
        None => {
            s.queues.push((sender, VecDeque::new(), false));
            s.queues.len() - 1
        }
    };
    &mut s.queues[i].1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lines(input: &[u8]) -> Vec<Result<String, String>> {
        let mut out = Vec::new();
        read_lines(input, |l| {
            out.push(l);
            true
        });
        out
    }

    #[test]
    fn a_bad_line_is_one_refusal_and_the_next_line_is_read() {
        let mut input = b"{\"cmd\":\"status\"}\r\n\xff\xfe{\"cmd\":\"x\"}\n".to_vec();
        input.extend(std::iter::repeat_n(b'a', 5000));
        input.extend(b"\nlast");
        let got = lines(&input);
        assert_eq!(got.len(), 4);
        assert_eq!(got[0], Ok("{\"cmd\":\"status\"}".to_string()));
        assert!(got[1].as_ref().unwrap_err().contains("not UTF-8 text (byte 1"), "{:?}", got[1]);
        assert!(got[2].as_ref().unwrap_err().contains("longer than 1024 bytes"), "{:?}", got[2]);
        assert_eq!(got[3], Ok("last".to_string()));
        // Exactly the cap is a line; one byte more is not (with or without a \r).
        let at = vec![b'b'; MAX_LINE_BYTES];
        assert_eq!(lines(&[at.as_slice(), b"\r\n"].concat())[0].as_ref().map(String::len), Ok(MAX_LINE_BYTES));
        assert!(lines(&[at.as_slice(), b"b\n"].concat())[0].is_err());
    }

    #[test]
    fn a_sender_is_served_in_order_and_in_turn_with_the_others() {
        let inbox = Inbox::default();
        for i in 0..10 {
            assert!(inbox.push(1, vec![i]));
        }
        assert!(inbox.push(2, vec![100, 101, 102]));
        assert!(inbox.push(3, vec![200]));
        // One group per sender in turn; a group stays whole.
        assert_eq!(inbox.take(6), vec![0, 100, 101, 102, 200, 1]);
        assert_eq!(inbox.take(100), (2..10).collect::<Vec<_>>());
        assert!(inbox.take(5).is_empty());
        for _ in 0..MAX_WAITING {
            inbox.try_push(4, vec![0]).unwrap();
        }
        assert_eq!(inbox.try_push(4, vec![0]).unwrap_err().0, Refused::Busy);
        inbox.hang_up(4);
        assert_eq!(inbox.take(MAX_WAITING + 10).len(), MAX_WAITING);
        inbox.close();
        assert!(!inbox.push(5, vec![1]));
    }
}
