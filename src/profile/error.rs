//! A profile problem, located in its file: `FILE:LINE: field 'NAME': problem`, and the
//! helpers that find the line of a field in the profile's text.

/// A profile problem, located in its file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileError {
    /// `FILE:LINE: field 'F': message` (line 0 = unknown, left out).
    #[error("{}", format_invalid(path, *line, field.as_deref(), message))]
    Invalid {
        path: String,
        line: usize,
        field: Option<String>,
        message: String,
    },
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("profile '{id}' not found in {dir}")]
    NotFound { id: String, dir: String },
    /// Looked up by a file name whose file declares another id.
    #[error(
        "profile '{id}' not found: {path} holds profile '{holds}' (profiles are named by the id inside the file): use '{holds}'"
    )]
    NamedOtherwise {
        id: String,
        path: String,
        holds: String,
    },
    #[error("profile '{id}' already exists: {path}")]
    Exists { id: String, path: String },
    /// Two or more files claim the same id: none is used until the operator resolves it.
    #[error("profile id '{id}' is used by {} files ({}): rename or remove all but one", paths.len(), paths.join(", "))]
    Duplicate { id: String, paths: Vec<String> },
    /// Another process holds the profile's lock ([`super::lock::ProfileLock`]).
    #[error("profile '{id}' is in use by another process{}: close it there first (a process that died releases it by itself)", pid.map(|p| format!(" (pid {p})")).unwrap_or_default())]
    InUse { id: String, pid: Option<u32> },
    #[error("{0}")]
    Other(String),
}

fn format_invalid(path: &str, line: usize, field: Option<&str>, message: &str) -> String {
    let mut s = path.to_string();
    if line > 0 {
        s.push_str(&format!(":{line}"));
    }
    s.push_str(": ");
    if let Some(f) = field {
        s.push_str(&format!("field '{f}': "));
    }
    // One line, always.
    s.push_str(&message.replace('\n', " "));
    s
}

pub(super) fn io_message(e: &std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::NotFound => "no such file".into(),
        std::io::ErrorKind::PermissionDenied => "permission denied".into(),
        _ => e.to_string(),
    }
}

/// Turn a toml error into `FILE:LINE: field 'F': message`.
pub(super) fn de_error(text: &str, origin: &str, e: &toml::de::Error) -> ProfileError {
    let message = e.message().trim().to_string();
    let (line, line_field) = match e.span() {
        Some(span) => {
            let line = line_of(text, span.start);
            (line, key_on_line(text, line))
        }
        None => (0, None),
    };
    // "missing field `x`" / "unknown field `x`, expected …": the quoted name is the field.
    let quoted = message
        .split('`')
        .nth(1)
        .filter(|_| message.contains("field `"))
        .map(str::to_string);
    let field = quoted.or(line_field);
    ProfileError::Invalid {
        path: origin.into(),
        line,
        field,
        message,
    }
}

/// 1-based line of byte offset `pos`.
fn line_of(text: &str, pos: usize) -> usize {
    text[..pos.min(text.len())].matches('\n').count() + 1
}

/// The key of a `key = value` line (1-based), if it is one.
fn key_on_line(text: &str, line: usize) -> Option<String> {
    let l = text.lines().nth(line.checked_sub(1)?)?.trim();
    if l.starts_with('#') || l.starts_with('[') {
        return None;
    }
    let (k, _) = l.split_once('=')?;
    let k = k.trim().trim_matches('"');
    if k.is_empty() {
        None
    } else {
        Some(k.to_string())
    }
}

/// Line (1-based) where dotted `field` is set in `text`: the key's line inside its
/// section, else the section header, else 1.
pub fn locate(text: &str, field: &str) -> usize {
    let (section, key) = match field.rsplit_once('.') {
        Some((s, k)) => (s, k),
        None => ("", field),
    };
    let mut current = String::new();
    let mut header_line = None;
    for (i, raw) in text.lines().enumerate() {
        let l = raw.trim();
        if let Some(h) = l.strip_prefix('[') {
            current = h
                .trim_start_matches('[')
                .trim_end_matches(']')
                .trim()
                .to_string();
            if current == section {
                header_line.get_or_insert(i + 1);
            }
            continue;
        }
        if let Some((k, _)) = l.split_once('=') {
            let k = k.trim().trim_matches('"');
            let full = if current.is_empty() {
                k.to_string()
            } else {
                format!("{current}.{k}")
            };
            if full == field || (current == section && k == key) {
                return i + 1;
            }
        }
    }
    // A key inside an inline table (`gains = { kp = 1 }`): the line of the table.
    match header_line {
        Some(l) => l,
        None if section.contains('.') => locate(text, section),
        None => 1,
    }
}
