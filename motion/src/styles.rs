//! Style labels: which style each clip of a dataset shows, read from a labels file of
//! `PREFIX STYLE` lines, where a clip takes the style of the longest prefix of its name.
//!
//! ```text
//! # comments and blank lines are ignored
//! cmu-dance/salsa/         salsa
//! cmu-cgspeed-mb2/02/02_05 everyday
//! ```

use crate::dataset::DatasetError;
use std::path::Path;

/// The label of unconditioned sampling: the network's "no style" input, never a clip's.
pub const ANY: &str = "any";
/// Styles one dataset may name (the network's table holds these and [`ANY`]).
pub const MAX_STYLES: usize = 15;
pub const MAX_LABELS_BYTES: u64 = 1 << 20;
const MAX_STYLE_NAME: usize = 24;

#[derive(Clone, Debug, PartialEq, Eq)]
struct Rule {
    prefix: String,
    style: String,
    line: usize,
}

/// A parsed labels file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StyleLabels {
    file: String,
    rules: Vec<Rule>,
}

/// A style name: 1-24 characters of `a-z`, `0-9`, `-` and `_`, not [`ANY`].
pub fn check_style_name(name: &str) -> Result<(), String> {
    if name == ANY {
        return Err(format!("'{ANY}' is the label of unconditioned sampling, not a clip's style"));
    }
    let ok = (1..=MAX_STYLE_NAME).contains(&name.len())
        && name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'_');
    if ok {
        Ok(())
    } else {
        Err(format!("style '{name}': use 1-{MAX_STYLE_NAME} characters of a-z, 0-9, '-' and '_'"))
    }
}

impl StyleLabels {
    /// Parses a labels file's text; `file` names it in errors.
    ///
    /// # Errors
    /// A line without exactly a prefix and a style, a bad style name, or a prefix given twice
    /// (each with its line number).
    pub fn parse(text: &str, file: &str) -> Result<StyleLabels, DatasetError> {
        let mut rules: Vec<Rule> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let content = raw.split('#').next().unwrap_or("").trim();
            if content.is_empty() {
                continue;
            }
            let fields: Vec<&str> = content.split_whitespace().collect();
            let [prefix, style] = fields[..] else {
                return Err(DatasetError(format!(
                    "{file}:{line}: expected 'PREFIX STYLE' (two fields), got {} in '{content}'",
                    fields.len()
                )));
            };
            check_style_name(style).map_err(|e| DatasetError(format!("{file}:{line}: {e}")))?;
            if let Some(earlier) = rules.iter().find(|r| r.prefix == prefix) {
                return Err(DatasetError(format!(
                    "{file}:{line}: prefix '{prefix}' is already labelled on line {}",
                    earlier.line
                )));
            }
            rules.push(Rule { prefix: prefix.to_string(), style: style.to_string(), line });
        }
        if rules.is_empty() {
            return Err(DatasetError(format!("{file}: no 'PREFIX STYLE' line")));
        }
        Ok(StyleLabels { file: file.to_string(), rules })
    }

    /// Reads and parses a labels file (a regular file of at most [`MAX_LABELS_BYTES`]).
    ///
    /// # Errors
    /// The file unreadable, too large, or malformed (named with the line).
    pub fn from_file(path: &Path) -> Result<StyleLabels, DatasetError> {
        let text = crate::read_text_capped(path, MAX_LABELS_BYTES)
            .map_err(|e| DatasetError(format!("style labels {}: {e}", path.display())))?;
        StyleLabels::parse(&text, &path.display().to_string())
    }

    /// The style of the clip `name`: its longest labelled prefix's.
    pub fn style_of(&self, name: &str) -> Option<&str> {
        self.rules
            .iter()
            .filter(|r| name.starts_with(&r.prefix))
            .max_by_key(|r| r.prefix.len())
            .map(|r| r.style.as_str())
    }

    /// Labels every clip of `names`, in order; the distinct styles come back sorted.
    ///
    /// # Errors
    /// Clips that no line labels (all named), or more than [`MAX_STYLES`] styles.
    pub fn label(&self, names: &[&str]) -> Result<(Vec<String>, Vec<String>), DatasetError> {
        let missing: Vec<&str> = names.iter().copied().filter(|n| self.style_of(n).is_none()).collect();
        if !missing.is_empty() {
            return Err(DatasetError(format!(
                "{}: no line labels {} clip(s): {}",
                self.file,
                missing.len(),
                missing.join(", ")
            )));
        }
        let labels: Vec<String> = names.iter().filter_map(|n| self.style_of(n)).map(str::to_string).collect();
        let mut styles = labels.clone();
        styles.sort();
        styles.dedup();
        if styles.len() > MAX_STYLES {
            return Err(DatasetError(format!(
                "{}: {} styles ({}), at most {MAX_STYLES}: merge some",
                self.file,
                styles.len(),
                styles.join(", ")
            )));
        }
        Ok((labels, styles))
    }

    /// Lines whose prefix labels none of `names` (line, prefix): stale lines a user should see.
    pub fn unused(&self, names: &[&str]) -> Vec<(usize, &str)> {
        self.rules
            .iter()
            .filter(|r| !names.iter().any(|n| n.starts_with(&r.prefix)))
            .map(|r| (r.line, r.prefix.as_str()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_longest_prefix_wins_and_every_clip_must_be_labelled() {
        let l = StyleLabels::parse("# styles\ncmu/02/ walk\ncmu/02/02_05 everyday # punches\n\n", "s.txt").unwrap();
        assert_eq!(l.style_of("cmu/02/02_01.bvh"), Some("walk"));
        assert_eq!(l.style_of("cmu/02/02_05.bvh"), Some("everyday"));
        assert_eq!(l.style_of("cmu/03/03_01.bvh"), None);
        let (labels, styles) = l.label(&["cmu/02/02_05.bvh", "cmu/02/02_01.bvh"]).unwrap();
        assert_eq!(labels, ["everyday", "walk"]);
        assert_eq!(styles, ["everyday", "walk"]);
        let e = l.label(&["cmu/02/02_01.bvh", "cmu/09/09_01.bvh"]).unwrap_err().0;
        assert!(e.contains("s.txt") && e.contains("1 clip(s): cmu/09/09_01.bvh"), "{e}");
        assert_eq!(l.unused(&["cmu/02/02_01.bvh"]), [(3, "cmu/02/02_05")]);
    }

    #[test]
    fn bad_lines_are_refused_with_file_and_line() {
        for (text, want) in [
            ("a walk run\n", "s.txt:1: expected 'PREFIX STYLE' (two fields), got 3"),
            ("a walk\nb Walk\n", "s.txt:2: style 'Walk'"),
            ("a any\n", "s.txt:1: 'any' is the label"),
            ("a walk\na run\n", "s.txt:2: prefix 'a' is already labelled on line 1"),
            ("# nothing\n", "s.txt: no 'PREFIX STYLE' line"),
        ] {
            let e = StyleLabels::parse(text, "s.txt").unwrap_err().0;
            assert!(e.contains(want), "{text:?}: {e}");
        }
        let many: String = (0..=MAX_STYLES).map(|i| format!("c{i} s{i}\n")).collect();
        let l = StyleLabels::parse(&many, "m.txt").unwrap();
        let names: Vec<String> = (0..=MAX_STYLES).map(|i| format!("c{i}")).collect();
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        assert!(l.label(&refs).unwrap_err().0.contains("at most 15"));
    }
}
