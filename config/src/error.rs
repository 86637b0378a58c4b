//! The one error type of this crate: a position in a file and a reason.

/// What class of problem a [`ConfigError`] reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// The file could not be read (missing, unreadable, not UTF-8). The position is `1:1` and
    /// the key path is `<file>`.
    Read,
    /// The text is not valid TOML.
    Syntax,
    /// Valid TOML that does not fit the schema: an unknown key, a missing key, a value of the
    /// wrong type, an unknown kind or enum value.
    Schema,
    /// A well-typed value that is not acceptable: out of range, a bad or duplicate name, a plugin
    /// input that does not exist or produces the wrong stream, a cycle, QoS for a stream the node
    /// does not produce.
    Invalid,
}

/// A configuration problem, displayed as `FILE:LINE:COLUMN: <key path>: <reason>`.
///
/// `line` and `column` are 1-based (the column counts characters, not bytes) and point at the
/// offending key or value. `key_path` looks like `daemon.status_interval_ms`, `source[1].fps` or
/// `plugin[0].qos.frames.buffer` (array indices are 0-based, in file order); a syntax error uses
/// the closest key path, or `<toml>` when there is none.
#[derive(Debug, Clone, PartialEq, Eq, Hash, thiserror::Error)]
#[error("{file}:{line}:{column}: {key_path}: {reason}")]
pub struct ConfigError {
    /// The class of problem.
    pub kind: ErrorKind,
    /// The file name as given (`<built-in>` for the built-in default).
    pub file: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column, in characters.
    pub column: usize,
    /// Where in the configuration: `source[1].fps`.
    pub key_path: String,
    /// What is wrong, in words.
    pub reason: String,
}

impl ConfigError {
    /// An error at byte `offset` of `text` (the line and column are computed from it); other
    /// crates with configuration files of their own (`panoptes-bridge`) report in this form.
    #[must_use]
    pub fn at(
        kind: ErrorKind,
        file: &str,
        text: &str,
        offset: usize,
        key_path: impl Into<String>,
        reason: impl Into<String>,
    ) -> ConfigError {
        let (line, column) = line_column(text, offset);
        ConfigError {
            kind,
            file: file.to_owned(),
            line,
            column,
            key_path: key_path.into(),
            reason: reason.into(),
        }
    }
}

/// 1-based line and character column of byte `offset` in `text` (clamped to the text).
pub(crate) fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line = before.matches('\n').count() + 1;
    let column = before[line_start..].chars().count() + 1;
    (line, column)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positions_are_one_based_characters() {
        let text = "a = 1\nbé = 2\n";
        assert_eq!(line_column(text, 0), (1, 1));
        assert_eq!(line_column(text, 4), (1, 5));
        assert_eq!(line_column(text, 6), (2, 1));
        // `=` after the two-byte `é`: byte 10, character column 4.
        assert_eq!(&text[10..11], "=");
        assert_eq!(line_column(text, 10), (2, 4));
        assert_eq!(line_column(text, 1000), (3, 1));
    }
}
