//! Libraries describe conditions; only the CLI names its flags (`src/flags.rs` turns a
//! `BadOption` field into its flag, and each command appends the flag that fixes a typed
//! error). This test reads every string literal in the library crates' sources and fails on
//! one that names a command-line flag (`--something`).

use std::path::{Path, PathBuf};

/// Literals allowed to contain `--`, each with its reason.
const ALLOWED: &[(&str, &str)] = &[
    // The prompt asks the model for a numbered list; `--` is not a flag there.
    ("grifdata-augment/src/prompt.rs", "---"),
];

/// The string literals of Rust source `text` (escapes left as written), with the line each
/// starts on. Comments, char literals and lifetimes are skipped; code after
/// `#[cfg(test)]` is test code and skipped too.
fn string_literals(text: &str) -> Vec<(usize, String)> {
    let text = text.split("#[cfg(test)]").next().unwrap_or(text);
    let bytes = text.as_bytes();
    let mut out = Vec::new();
    let (mut i, mut line) = (0, 1);
    while i < bytes.len() {
        match bytes[i] {
            b'\n' => {
                line += 1;
                i += 1;
            }
            b'/' if bytes.get(i + 1) == Some(&b'/') => {
                while i < bytes.len() && bytes[i] != b'\n' {
                    i += 1;
                }
            }
            b'/' if bytes.get(i + 1) == Some(&b'*') => {
                let end = text[i + 2..]
                    .find("*/")
                    .map_or(bytes.len(), |e| i + 2 + e + 2);
                line += text[i..end].matches('\n').count();
                i = end;
            }
            b'\'' => {
                // A char literal ('"', '\'') or a lifetime ('a).
                if bytes.get(i + 1) == Some(&b'\\') {
                    i += text[i + 2..].find('\'').map_or(bytes.len(), |e| e + 3);
                } else if bytes.get(i + 2) == Some(&b'\'') {
                    i += 3;
                } else {
                    i += 1;
                }
            }
            b'r' if matches!(bytes.get(i + 1), Some(b'"' | b'#'))
                && (i == 0 || !bytes[i - 1].is_ascii_alphanumeric()) =>
            {
                let hashes = bytes[i + 1..].iter().take_while(|&&b| b == b'#').count();
                if bytes.get(i + 1 + hashes) != Some(&b'"') {
                    i += 1;
                    continue;
                }
                let start = i + 2 + hashes;
                let closing = format!("\"{}", "#".repeat(hashes));
                let end = text[start..]
                    .find(&closing)
                    .map_or(bytes.len(), |e| start + e);
                out.push((line, text[start..end].to_owned()));
                line += text[start..end].matches('\n').count();
                i = end + closing.len();
            }
            b'"' => {
                let start = i + 1;
                let mut j = start;
                while j < bytes.len() && bytes[j] != b'"' {
                    j += if bytes[j] == b'\\' { 2 } else { 1 };
                }
                out.push((line, text[start..j.min(bytes.len())].to_owned()));
                line += text[start..j.min(bytes.len())].matches('\n').count();
                i = j + 1;
            }
            _ => i += 1,
        }
    }
    out
}

fn names_a_flag(literal: &str) -> bool {
    literal
        .match_indices("--")
        .any(|(at, _)| literal[at + 2..].starts_with(|c: char| c.is_ascii_lowercase()))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn the_scanner_finds_flags_in_literals_only() {
    let source = "// --comment\nlet a = \"use --force\";\nlet b = '\"'; let c = r#\"raw --raw\"#;\nlet d = \"x -- y\";\n#[cfg(test)]\nlet e = \"--test\";";
    let flagged: Vec<(usize, String)> = string_literals(source)
        .into_iter()
        .filter(|(_, s)| names_a_flag(s))
        .collect();
    assert_eq!(
        flagged,
        [(2, "use --force".to_owned()), (3, "raw --raw".to_owned())]
    );
}

#[test]
fn library_messages_name_no_command_line_flags() {
    let crates = Path::new(env!("CARGO_MANIFEST_DIR")).join("crates");
    let mut files = Vec::new();
    for entry in std::fs::read_dir(&crates).unwrap() {
        let src = entry.unwrap().path().join("src");
        if src.is_dir() {
            rust_files(&src, &mut files);
        }
    }
    assert!(
        files.len() > 20,
        "found only {} library sources",
        files.len()
    );
    let mut offenders = Vec::new();
    for file in &files {
        let relative = file
            .strip_prefix(&crates)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        let text = std::fs::read_to_string(file).unwrap();
        for (line, literal) in string_literals(&text) {
            let allowed = ALLOWED
                .iter()
                .any(|(f, pattern)| relative == *f && literal.contains(pattern));
            if names_a_flag(&literal) && !allowed {
                offenders.push(format!("crates/{relative}:{line}: {literal:?}"));
            }
        }
    }
    assert!(
        offenders.is_empty(),
        "library strings name CLI flags; describe the condition (or return a BadOption / a typed error) and let src/ name the flag:\n{}",
        offenders.join("\n")
    );
}
