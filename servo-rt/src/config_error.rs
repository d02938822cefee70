//! One line for a config error, shared by the binaries' TOML loaders.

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
