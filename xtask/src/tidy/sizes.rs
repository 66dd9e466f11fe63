//! The size limits of the code map: no source file over [`MAX_FILE_LINES`] lines and no
//! function over [`MAX_FN_LINES`] lines, counted in each crate's `src/` up to its
//! top-level `#[cfg(test)]` module (tests, benches and examples are not counted).
//!
//! A function's length runs from its `fn` line to its closing brace; a function nested
//! in another counts toward the outer one. Braces inside comments, string literals
//! (raw ones too) and character literals are skipped.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// The longest a source file may be (lines before its tests).
pub const MAX_FILE_LINES: usize = 700;
/// The longest a function may be.
pub const MAX_FN_LINES: usize = 80;

/// One function's extent.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct FnLength {
    /// Lines from `fn` to the closing brace.
    pub lines: usize,
    /// The file.
    pub file: PathBuf,
    /// 1-based line of `fn`.
    pub line: usize,
    /// The function's name.
    pub name: String,
}

/// A file's counted lines.
pub type FileLength = (usize, PathBuf);

/// Every counted file's length and every function's, for the files given.
pub fn measure(files: &[PathBuf]) -> Result<(Vec<FileLength>, Vec<FnLength>)> {
    let mut file_lengths = Vec::new();
    let mut functions = Vec::new();
    for file in files {
        let text =
            std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let code = code_lines(&text);
        file_lengths.push((code.len(), file.clone()));
        functions.extend(function_lengths(&code, file));
    }
    Ok((file_lengths, functions))
}

/// The problems: files and functions over the limits.
pub fn problems(file_lengths: &[FileLength], functions: &[FnLength]) -> Vec<String> {
    let mut problems: Vec<String> = file_lengths
        .iter()
        .filter(|(n, _)| *n > MAX_FILE_LINES)
        .map(|(n, f)| {
            format!(
                "{}: {n} lines before its tests (at most {MAX_FILE_LINES}): split it by job",
                f.display()
            )
        })
        .collect();
    problems.extend(
        functions
            .iter()
            .filter(|f| f.lines > MAX_FN_LINES)
            .map(|f| {
                format!(
                    "{}:{}: fn {} has {} lines (at most {MAX_FN_LINES})",
                    f.file.display(),
                    f.line,
                    f.name,
                    f.lines
                )
            }),
    );
    problems
}

/// The file's lines up to its top-level `#[cfg(test)]`, each with comments, string and
/// character literals blanked out (so that only code braces remain).
fn code_lines(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut state = Lexer::Code;
    for line in text.lines() {
        if line.starts_with("#[cfg(test)]") {
            break;
        }
        let (code, next) = strip(line, state);
        state = next;
        out.push(code);
    }
    out
}

/// What the lexer is inside at a line break.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Lexer {
    Code,
    /// A `"..."` string.
    Str,
    /// A raw string closed by `"` and this many `#`.
    RawStr(usize),
    /// A `/* */` comment, nested this deep.
    Block(usize),
}

/// The code of `line` with comments and literals removed, and the state at its end.
fn strip(line: &str, mut state: Lexer) -> (String, Lexer) {
    let chars: Vec<char> = line.chars().collect();
    let mut out = String::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let next = chars.get(i + 1).copied();
        match state {
            Lexer::Str => match c {
                '\\' => i += 1,
                '"' => state = Lexer::Code,
                _ => {}
            },
            Lexer::RawStr(hashes) => {
                if c == '"' && chars[i + 1..].iter().take_while(|&&h| h == '#').count() >= hashes {
                    i += hashes;
                    state = Lexer::Code;
                }
            }
            Lexer::Block(depth) => match (c, next) {
                ('*', Some('/')) => {
                    i += 1;
                    state = if depth == 1 {
                        Lexer::Code
                    } else {
                        Lexer::Block(depth - 1)
                    };
                }
                ('/', Some('*')) => {
                    i += 1;
                    state = Lexer::Block(depth + 1);
                }
                _ => {}
            },
            Lexer::Code => match (c, next) {
                ('/', Some('/')) => break,
                ('/', Some('*')) => {
                    i += 1;
                    state = Lexer::Block(1);
                }
                ('"', _) => state = Lexer::Str,
                ('r', Some('"' | '#')) if !ident_before(&chars, i) => {
                    let hashes = chars[i + 1..].iter().take_while(|&&h| h == '#').count();
                    if chars.get(i + 1 + hashes) == Some(&'"') {
                        i += 1 + hashes;
                        state = Lexer::RawStr(hashes);
                    } else {
                        out.push(c);
                    }
                }
                ('\'', _) => i += char_literal_len(&chars[i..]).saturating_sub(1),
                _ => out.push(c),
            },
        }
        i += 1;
    }
    (out, state)
}

/// True when the character before `i` continues an identifier (so `r` is not a raw
/// string's prefix).
fn ident_before(chars: &[char], i: usize) -> bool {
    i > 0 && (chars[i - 1].is_alphanumeric() || chars[i - 1] == '_')
}

/// The length of a character literal starting at `chars[0] == '\''`, or 1 for a
/// lifetime or label.
fn char_literal_len(chars: &[char]) -> usize {
    match chars.get(1) {
        Some('\\') => chars
            .iter()
            .skip(2)
            .position(|&c| c == '\'')
            .map_or(1, |p| p + 3),
        Some(_) if chars.get(2) == Some(&'\'') => 3,
        _ => 1,
    }
}

/// The functions in `code` (from [`code_lines`]) with their lengths.
fn function_lengths(code: &[String], file: &Path) -> Vec<FnLength> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < code.len() {
        let Some(name) = fn_name(&code[i]) else {
            i += 1;
            continue;
        };
        let (mut depth, mut opened, mut j) = (0i64, false, i);
        while j < code.len() {
            for c in code[j].chars() {
                match c {
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' => depth -= 1,
                    _ => {}
                }
            }
            if (opened && depth <= 0) || (!opened && code[j].trim_end().ends_with(';')) {
                break;
            }
            j += 1;
        }
        if opened {
            out.push(FnLength {
                lines: j.min(code.len() - 1) - i + 1,
                file: file.to_owned(),
                line: i + 1,
                name,
            });
            i = j + 1;
        } else {
            i += 1;
        }
    }
    out
}

/// The name of the function a line declares (`fn name`, after any visibility and
/// qualifiers), if it does.
fn fn_name(line: &str) -> Option<String> {
    let words: Vec<&str> = line
        .split(|c: char| !(c.is_alphanumeric() || c == '_'))
        .filter(|w| !w.is_empty())
        .collect();
    let at = words.iter().position(|w| *w == "fn")?;
    let qualifiers = [
        "pub", "crate", "super", "self", "in", "const", "async", "unsafe", "extern", "C",
    ];
    if !words[..at].iter().all(|w| qualifiers.contains(w)) {
        return None;
    }
    words.get(at + 1).map(|w| (*w).to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lengths(text: &str) -> Vec<(String, usize)> {
        function_lengths(&code_lines(text), Path::new("x.rs"))
            .into_iter()
            .map(|f| (f.name, f.lines))
            .collect()
    }

    #[test]
    fn braces_in_strings_comments_and_chars_do_not_count() {
        let text = "pub(crate) fn a() {\n    let s = \"{{ {\";\n    // }\n    let c = '{';\n    \
                    let r = r#\"}\"#;\n    /* } */\n}\nfn b<'x>(v: &'x str) -> &'x str {\n    v\n}\n\
                    fn decl();\n#[cfg(test)]\nmod tests { fn long() {\n}\n}\n";
        assert_eq!(lengths(text), vec![("a".into(), 7), ("b".into(), 3)]);
    }

    #[test]
    fn a_long_function_and_file_are_problems() {
        let body: String = (0..MAX_FN_LINES)
            .map(|i| format!("    let x{i} = {i};\n"))
            .collect();
        let text = format!("fn long() {{\n{body}}}\n");
        let functions = function_lengths(&code_lines(&text), Path::new("x.rs"));
        assert_eq!(functions[0].lines, MAX_FN_LINES + 2);
        let problems = problems(&[(MAX_FILE_LINES + 1, PathBuf::from("x.rs"))], &functions);
        assert_eq!(problems.len(), 2, "{problems:?}");
        assert!(problems[1].contains("fn long has 82 lines"), "{problems:?}");
    }
}
