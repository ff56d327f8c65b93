//! [`ConfigError`]: what went wrong, in which file, at which key.

use std::fmt;
use std::path::{Path, PathBuf};

use toml::de::{DeTable, DeValue};
use toml::Spanned;

/// Why a configuration file was refused. Every variant names the file; all but [`ConfigError::Io`]
/// and [`ConfigError::Syntax`] name the key as its dotted path (`airframe.mass_kg`,
/// `imu.notches[1].centre_hz`, `control.pwm.col.max_us`).
#[derive(Debug)]
pub enum ConfigError {
    /// The file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The file is not valid TOML.
    Syntax {
        /// The file.
        path: PathBuf,
        /// 1-based line of the error (0 when the parser gave no position).
        line: usize,
        /// 1-based column, in characters (0 when the parser gave no position).
        column: usize,
        /// The parser's message.
        message: String,
    },
    /// A key (or section) the schema does not have: usually a typo.
    UnknownKey {
        /// The file.
        path: PathBuf,
        /// Dotted path of the unknown key.
        key: String,
    },
    /// A required key is absent.
    Missing {
        /// The file.
        path: PathBuf,
        /// Dotted path of the missing key.
        key: String,
        /// What the key should hold.
        expected: String,
    },
    /// A key holds a value of the wrong type, out of range, or inconsistent with another key.
    Invalid {
        /// The file.
        path: PathBuf,
        /// Dotted path of the key.
        key: String,
        /// What the key should hold.
        expected: String,
        /// What it holds (as TOML).
        found: String,
    },
}

impl ConfigError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            ConfigError::Io { path, .. }
            | ConfigError::Syntax { path, .. }
            | ConfigError::UnknownKey { path, .. }
            | ConfigError::Missing { path, .. }
            | ConfigError::Invalid { path, .. } => path,
        }
    }

    /// The same error about another file (a layered configuration: the layer that set the key).
    pub fn with_path(mut self, new: &Path) -> Self {
        match &mut self {
            ConfigError::Io { path, .. }
            | ConfigError::Syntax { path, .. }
            | ConfigError::UnknownKey { path, .. }
            | ConfigError::Missing { path, .. }
            | ConfigError::Invalid { path, .. } => new.clone_into(path),
        }
        self
    }

    /// The dotted key the error is about, if it is about one.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::UnknownKey { key, .. }
            | ConfigError::Missing { key, .. }
            | ConfigError::Invalid { key, .. } => Some(key),
            ConfigError::Io { .. } | ConfigError::Syntax { .. } => None,
        }
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Io { path, source } => {
                write!(f, "{}: cannot read the file: {source}", path.display())
            }
            ConfigError::Syntax {
                path,
                line,
                column,
                message,
            } => write!(
                f,
                "{}:{line}:{column}: TOML syntax error: {message}",
                path.display()
            ),
            ConfigError::UnknownKey { path, key } => write!(
                f,
                "{}: {key}: unknown key (not in the schema, see docs/config.md; a typo?)",
                path.display()
            ),
            ConfigError::Missing {
                path,
                key,
                expected,
            } => write!(f, "{}: {key}: missing, expected {expected}", path.display()),
            ConfigError::Invalid {
                path,
                key,
                expected,
                found,
            } => write!(
                f,
                "{}: {key}: expected {expected}, found {found}",
                path.display()
            ),
        }
    }
}

impl std::error::Error for ConfigError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ConfigError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// 1-based line and column (in characters) of byte offset `at` in `text`.
pub(crate) fn line_column(text: &str, at: usize) -> (usize, usize) {
    let at = at.min(text.len());
    let before = text.get(..at).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before.get(line_start..).map_or(0, |s| s.chars().count()) + 1;
    (line, column)
}

/// A syntax error from toml's parser, with its position.
pub(crate) fn syntax(path: &Path, text: &str, err: &toml::de::Error) -> ConfigError {
    let (line, column) = err
        .span()
        .map_or((0, 0), |span| line_column(text, span.start));
    ConfigError::Syntax {
        path: path.to_owned(),
        line,
        column,
        message: err.message().trim().to_owned(),
    }
}

/// A serde error from deserialising a syntactically valid document into the schema: an unknown key
/// (`deny_unknown_fields`) or a section of the wrong type (`airframe = 3`). The key is found from
/// the error's span in the spanned document.
pub(crate) fn schema(
    path: &Path,
    text: &str,
    doc: &Spanned<DeTable<'_>>,
    err: &toml::de::Error,
) -> ConfigError {
    let message = err.message().trim();
    let key = err
        .span()
        .and_then(|span| key_at(doc.get_ref(), span.start, ""));
    match (key, message) {
        (Some(key), m) if m.starts_with("unknown field") => ConfigError::UnknownKey {
            path: path.to_owned(),
            key,
        },
        (Some(key), m) if m.starts_with("invalid type: ") => {
            let rest = m.trim_start_matches("invalid type: ");
            let (found, expected) = rest.split_once(", expected ").unwrap_or((rest, "?"));
            let expected = if expected.starts_with("struct ") {
                "a table".to_owned()
            } else if expected == "a sequence" {
                "an array of tables".to_owned()
            } else {
                expected.to_owned()
            };
            ConfigError::Invalid {
                path: path.to_owned(),
                key,
                expected,
                found: found.to_owned(),
            }
        }
        _ => syntax(path, text, err),
    }
}

/// Dotted path of the key (or value) whose span contains byte `at`. Standard tables' spans are
/// their headers only, so every branch is searched.
fn key_at(table: &DeTable<'_>, at: usize, prefix: &str) -> Option<String> {
    for (k, v) in table.iter() {
        let name = if prefix.is_empty() {
            k.get_ref().to_string()
        } else {
            format!("{prefix}.{}", k.get_ref())
        };
        if k.span().contains(&at) {
            return Some(name);
        }
        if let Some(found) = value_at(v, at, &name) {
            return Some(found);
        }
    }
    None
}

fn value_at(v: &Spanned<DeValue<'_>>, at: usize, name: &str) -> Option<String> {
    match v.get_ref() {
        DeValue::Table(t) => key_at(t, at, name).or_else(|| {
            // An inline table's span covers its braces; a header's, the header.
            v.span().contains(&at).then(|| name.to_owned())
        }),
        DeValue::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, item)| value_at(item, at, &format!("{name}[{i}]")))
            .or_else(|| v.span().contains(&at).then(|| name.to_owned())),
        _ => v.span().contains(&at).then(|| name.to_owned()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_and_column_are_one_based_and_count_characters() {
        let text = "a = 1\nµ = 2\nbad";
        assert_eq!(line_column(text, 0), (1, 1));
        assert_eq!(line_column(text, 6), (2, 1));
        // "µ" is 2 bytes: the space after it is byte 8, character 2.
        assert_eq!(line_column(text, 8), (2, 2));
        assert_eq!(line_column(text, text.len()), (3, 4));
        assert_eq!(line_column(text, 10_000), (3, 4));
    }
}
