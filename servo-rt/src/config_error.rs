//! A config error and its one line, shared by the binaries' TOML loaders.

/// One line for a config error: `file:line: "the line": reason`, from the byte offset a
/// parser reported (the binaries' TOML errors go through this).
pub fn located_error(file: &str, text: &str, offset: Option<usize>, reason: &str) -> String {
    let reason = reason.replace('\n', " ");
    match offset {
        Some(at) => {
            let line = text[..at.min(text.len())].matches('\n').count() + 1;
            let src = text.lines().nth(line - 1).unwrap_or("").trim();
            format!("{file}:{line}: {src:?}: {}", reason.trim())
        }
        None => format!("{file}: {}", reason.trim()),
    }
}

/// A config that cannot be used: one line with the file, the key and the reason (what every
/// binary's `config::load` refuses a file with).
#[derive(Debug)]
pub struct ConfigError(pub String);

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
