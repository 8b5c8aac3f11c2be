//! Which rig field is wrong when `serde-json-core` can only say "a field is missing, unknown or
//! repeated": a small walk over the rig object's keys and each servo object's keys, run only
//! after such a failure, that names the servo and the field.

use crate::error::{Error, FieldName};

/// The rig object's fields, each with whether it must be present.
const RIG: &[(&str, bool)] = &[("name", true), ("update_hz", false), ("watchdog_ms", false), ("servos", true)];
/// A servo's fields, each with whether it must be present (the others have defaults).
const SERVO: &[(&str, bool)] = &[
    ("name", true),
    ("channel", true),
    ("joint", true),
    ("axis", true),
    ("gain", false),
    ("offset_deg", false),
    ("min_deg", true),
    ("max_deg", true),
    ("home_deg", false),
    ("max_speed_dps", true),
    ("max_accel_dps2", true),
    ("min_us", true),
    ("max_us", true),
    ("center_us", true),
    ("us_per_deg", true),
    ("direction", false),
    ("attention", false),
    ("dmx_bits", false),
];

/// Fields whose value is a string; every other field's is a number.
const STRINGS: &[&str] = &["name", "joint", "axis"];

/// Whether `t` is a JSON number: `-? digits (. digits)? ([eE] [+-]? digits)?`.
fn is_number(t: &[u8]) -> bool {
    let mut i = 0;
    let digits = |i: &mut usize| {
        let start = *i;
        while t.get(*i).is_some_and(u8::is_ascii_digit) {
            *i += 1;
        }
        *i > start
    };
    if t.get(i) == Some(&b'-') {
        i += 1;
    }
    if !digits(&mut i) {
        return false;
    }
    if t.get(i) == Some(&b'.') {
        i += 1;
        if !digits(&mut i) {
            return false;
        }
    }
    if matches!(t.get(i), Some(b'e' | b'E')) {
        i += 1;
        if matches!(t.get(i), Some(b'+' | b'-')) {
            i += 1;
        }
        if !digits(&mut i) {
            return false;
        }
    }
    i == t.len()
}

struct Cursor<'j> {
    s: &'j [u8],
    i: usize,
}

impl<'j> Cursor<'j> {
    fn ws(&mut self) {
        while self.s.get(self.i).is_some_and(|c| c.is_ascii_whitespace()) {
            self.i += 1;
        }
    }
    fn peek(&mut self) -> Option<u8> {
        self.ws();
        self.s.get(self.i).copied()
    }
    fn eat(&mut self, c: u8) -> Option<()> {
        (self.peek()? == c).then(|| self.i += 1)
    }
    /// A string's contents (escapes are not supported by the rig reader either).
    fn string(&mut self) -> Option<&'j [u8]> {
        self.eat(b'"')?;
        let start = self.i;
        while *self.s.get(self.i)? != b'"' {
            self.i += 1;
        }
        self.i += 1;
        self.s.get(start..self.i - 1)
    }
    /// Checks that field `key`'s value (at the cursor) has the field's kind, and skips it.
    fn typed_value(&mut self, key: &[u8], servo: usize) -> Found {
        let wants_string = STRINGS.iter().any(|f| f.as_bytes() == key);
        let problem = match self.peek()? {
            b'"' if wants_string => None,
            b'"' => Some("must be a number, not a string"),
            _ if wants_string => Some("must be a string"),
            b'-' | b'0'..=b'9' => {
                let start = self.i;
                self.skip()?;
                let token = self.s.get(start..self.i)?;
                let end = token.iter().rposition(|c| !c.is_ascii_whitespace()).map_or(0, |p| p + 1);
                (!is_number(token.get(..end)?)).then_some("is not a valid number")
            }
            _ => Some("must be a number"),
        };
        if let Some(problem) = problem {
            return Some(Some(Error::RigField { servo, field: FieldName::of(key), problem }));
        }
        self.skip()?;
        Some(None)
    }

    /// Skips one value of any kind.
    fn skip(&mut self) -> Option<()> {
        match self.peek()? {
            b'"' => self.string().map(|_| ()),
            b'{' | b'[' => {
                let mut depth = 0usize;
                loop {
                    match *self.s.get(self.i)? {
                        b'"' => {
                            self.string()?;
                            continue;
                        }
                        b'{' | b'[' => depth += 1,
                        b'}' | b']' => {
                            depth = depth.saturating_sub(1);
                            if depth == 0 {
                                self.i += 1;
                                return Some(());
                            }
                        }
                        _ => {}
                    }
                    self.i += 1;
                }
            }
            _ => {
                while self.s.get(self.i).is_some_and(|c| !matches!(c, b',' | b'}' | b']')) {
                    self.i += 1;
                }
                Some(())
            }
        }
    }
}

/// What a walk step found: `None` when the JSON could not be read, `Some(None)` when all is
/// well so far, `Some(Some(e))` at the first field problem.
type Found = Option<Option<Error>>;

/// Reads one field's value itself (the servos array), given the key and the cursor.
type Inner<'a, 'j> = &'a mut dyn FnMut(&'j [u8], &mut Cursor<'j>) -> Found;

/// The first field problem of an object whose keys must come from `known`, each at most once,
/// with every required one present; `inner(key, cursor)` reads a value itself where it
/// returns `Some` (the servos array), otherwise the value is skipped.
fn check_object<'j>(c: &mut Cursor<'j>, known: &[(&str, bool)], servo: usize, inner: Inner<'_, 'j>) -> Found {
    c.eat(b'{')?;
    let mut seen = 0u32;
    if c.peek()? != b'}' {
        loop {
            let key = c.string()?;
            c.eat(b':')?;
            let Some(k) = known.iter().position(|(f, _)| f.as_bytes() == key) else {
                return Some(Some(Error::RigField { servo, field: FieldName::of(key), problem: "is not a rig field" }));
            };
            if seen & (1 << k) != 0 {
                return Some(Some(Error::RigField { servo, field: FieldName::of(key), problem: "is repeated" }));
            }
            seen |= 1 << k;
            if let Some(e) = inner(key, c)? {
                return Some(Some(e));
            }
            match c.peek()? {
                b',' => c.i += 1,
                b'}' => break,
                _ => return None,
            }
        }
    }
    c.eat(b'}')?;
    for (k, (name, required)) in known.iter().enumerate() {
        if *required && seen & (1 << k) == 0 {
            return Some(Some(Error::RigField { servo, field: FieldName::of(name.as_bytes()), problem: "is missing" }));
        }
    }
    Some(None)
}

/// The named field error behind a rig that `serde-json-core` refused with one of its generic
/// errors (a custom error, a bad number or type, which carry no position), if the walk finds
/// one (`None`: no field problem found, or JSON this walk cannot read).
pub(crate) fn diagnose(json: &[u8]) -> Option<Error> {
    let mut c = Cursor { s: json, i: 0 };
    let mut servos = 0usize;
    let mut walk_servos = |key: &[u8], c: &mut Cursor| -> Found {
        if key != b"servos" {
            return c.typed_value(key, usize::MAX);
        }
        c.eat(b'[')?;
        if c.peek()? == b']' {
            c.i += 1;
            return Some(None);
        }
        loop {
            let servo = servos;
            if let Some(e) = check_object(c, SERVO, servo, &mut |key, c| c.typed_value(key, servo))? {
                return Some(Some(e));
            }
            servos += 1;
            match c.peek()? {
                b',' => c.i += 1,
                b']' => {
                    c.i += 1;
                    break;
                }
                _ => return None,
            }
        }
        if servos > crate::rig::MAX_SERVOS {
            return Some(Some(Error::RigValue { servo: usize::MAX, what: "servos (at most 32)" }));
        }
        Some(None)
    };
    check_object(&mut c, RIG, usize::MAX, &mut walk_servos)?
}
