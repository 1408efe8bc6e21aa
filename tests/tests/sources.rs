//! Checks over the workspace's Rust sources, read as text:
//!
//! - every `unsafe` block says why it is sound, in a `// SAFETY:` comment
//!   on its line or just above it;
//! - no string literal of the library (`host/src`) names a command-line
//!   flag: the library names the field a caller set, and the CLI prints it
//!   as its flag (`host/cli/src/flags.rs`);
//! - no two modules of the library import each other in a circle.

use std::path::{Path, PathBuf};

use oodtool_tests::workspace_root;

/// A source file split into its code (comments and literals blanked to
/// spaces, newlines kept, so byte offsets and line numbers hold) and its
/// string literals (contents, with the byte offset of each).
struct Lexed {
    code: String,
    strings: Vec<(usize, String)>,
}

fn is_ident(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

fn lex(src: &str) -> Lexed {
    let s = src.as_bytes();
    let mut code = s.to_vec();
    let mut strings = Vec::new();
    let blank = |code: &mut Vec<u8>, from: usize, to: usize| {
        for b in &mut code[from..to] {
            if *b != b'\n' {
                *b = b' ';
            }
        }
    };
    let mut i = 0;
    while i < s.len() {
        let prev_ident = i > 0 && is_ident(s[i - 1]);
        if s[i..].starts_with(b"//") {
            let end = s[i..]
                .iter()
                .position(|&b| b == b'\n')
                .map_or(s.len(), |p| i + p);
            blank(&mut code, i, end);
            i = end;
            continue;
        }
        if s[i..].starts_with(b"/*") {
            let (mut depth, mut j) = (1, i + 2);
            while j < s.len() && depth > 0 {
                if s[j..].starts_with(b"/*") {
                    depth += 1;
                    j += 2;
                } else if s[j..].starts_with(b"*/") {
                    depth -= 1;
                    j += 2;
                } else {
                    j += 1;
                }
            }
            blank(&mut code, i, j);
            i = j;
            continue;
        }
        // Raw strings: r"..", r#".."#, br#".."#, cr#".."#.
        if !prev_ident {
            let mut j = i;
            if s[j] == b'b' || s[j] == b'c' {
                j += 1;
            }
            if j < s.len() && s[j] == b'r' {
                let mut k = j + 1;
                while k < s.len() && s[k] == b'#' {
                    k += 1;
                }
                if k < s.len() && s[k] == b'"' {
                    let hashes = k - j - 1;
                    let close: Vec<u8> = std::iter::once(b'"')
                        .chain(std::iter::repeat_n(b'#', hashes))
                        .collect();
                    let start = k + 1;
                    let end = s[start..]
                        .windows(close.len())
                        .position(|w| w == close.as_slice())
                        .map_or(s.len(), |p| start + p);
                    strings.push((i, src[start..end].to_owned()));
                    let after = (end + close.len()).min(s.len());
                    blank(&mut code, i, after);
                    i = after;
                    continue;
                }
            }
        }
        // Plain strings, with b"" and c"" prefixes.
        let quote = if s[i] == b'"' {
            Some(i)
        } else if !prev_ident && (s[i] == b'b' || s[i] == b'c') && s.get(i + 1) == Some(&b'"') {
            Some(i + 1)
        } else {
            None
        };
        if let Some(q) = quote {
            let mut j = q + 1;
            while j < s.len() && s[j] != b'"' {
                j += if s[j] == b'\\' { 2 } else { 1 };
            }
            let end = j.min(s.len());
            strings.push((i, src[q + 1..end].to_owned()));
            blank(&mut code, i, (end + 1).min(s.len()));
            i = end + 1;
            continue;
        }
        // A char literal ('a', '\n', '\u{..}', '"'); a lifetime is left be.
        if s[i] == b'\'' {
            if s.get(i + 1) == Some(&b'\\') {
                let mut j = i + 2;
                while j < s.len() && s[j] != b'\'' {
                    j += 1;
                }
                blank(&mut code, i, (j + 1).min(s.len()));
                i = j + 1;
                continue;
            }
            if let Some(c) = src[i + 1..].chars().next() {
                let j = i + 1 + c.len_utf8();
                if s.get(j) == Some(&b'\'') {
                    blank(&mut code, i, j + 1);
                    i = j + 1;
                    continue;
                }
            }
        }
        i += 1;
    }
    Lexed {
        code: String::from_utf8(code).expect("only ASCII was blanked"),
        strings,
    }
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset].bytes().filter(|&b| b == b'\n').count()
}

/// Byte ranges of `#[cfg(test)] mod name { ... }` in lexed code.
fn test_modules(code: &str) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(p) = code[from..].find("#[cfg(test)]") {
        let start = from + p;
        from = start + 1;
        let rest = code[start + "#[cfg(test)]".len()..].trim_start();
        let Some(rest) = rest.strip_prefix("mod ") else {
            continue;
        };
        let name_len = rest.bytes().take_while(|&b| is_ident(b)).count();
        if !rest[name_len..].trim_start().starts_with('{') {
            continue;
        }
        let open = code.len() - rest.len() + name_len + rest[name_len..].find('{').unwrap();
        let mut depth = 0usize;
        for (k, b) in code.bytes().enumerate().skip(open) {
            match b {
                b'{' => depth += 1,
                b'}' => {
                    depth -= 1;
                    if depth == 0 {
                        out.push((start, k + 1));
                        break;
                    }
                }
                _ => {}
            }
        }
    }
    out
}

/// The `.rs` files under `dir`, passing over build outputs and vendored
/// dependencies.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if path.is_dir() {
            if !matches!(name.as_str(), "target" | "deps" | ".git") && !name.starts_with('.') {
                rust_files(&path, out);
            }
        } else if name.ends_with(".rs") {
            out.push(path);
        }
    }
}

fn workspace_sources() -> Vec<PathBuf> {
    let root = workspace_root();
    let mut files = Vec::new();
    for dir in ["host", "sdk", "plugins", "examples", "tests"] {
        rust_files(&root.join(dir), &mut files);
    }
    files.sort();
    files
}

/// Where the `unsafe` blocks of `src` start (line numbers from 0), with
/// whether a `// SAFETY:` comment covers each: on its line, on one of the
/// three lines above, or in the comment block that ends just above those.
fn unsafe_blocks(src: &str) -> Vec<(usize, bool)> {
    let lexed = lex(src);
    let code = &lexed.code;
    let lines: Vec<&str> = src.lines().collect();
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(p) = code[from..].find("unsafe") {
        let at = from + p;
        from = at + "unsafe".len();
        let before = code[..at].bytes().last();
        let after = code[from..].trim_start();
        if before.is_some_and(is_ident)
            || code.as_bytes().get(from).copied().is_some_and(is_ident)
            || !after.starts_with('{')
        {
            continue;
        }
        let line = line_of(code, at);
        let mut covered = (line.saturating_sub(3)..=line)
            .any(|l| lines.get(l).is_some_and(|t| t.contains("SAFETY:")));
        if !covered {
            // A longer comment directly above.
            let mut l = line.saturating_sub(3);
            while l > 0 && lines[l - 1].trim_start().starts_with("//") {
                l -= 1;
                if lines[l].contains("SAFETY:") {
                    covered = true;
                    break;
                }
            }
        }
        out.push((line, covered));
    }
    out
}

#[test]
fn every_unsafe_block_in_the_workspace_says_why_it_is_sound() {
    let root = workspace_root();
    let mut missing = Vec::new();
    let mut blocks = 0;
    for file in workspace_sources() {
        let src = std::fs::read_to_string(&file).unwrap();
        for (line, covered) in unsafe_blocks(&src) {
            blocks += 1;
            if !covered {
                missing.push(format!(
                    "{}:{}",
                    file.strip_prefix(&root).unwrap().display(),
                    line + 1
                ));
            }
        }
    }
    assert!(
        blocks >= 50,
        "only {blocks} unsafe blocks found: is the scan broken?"
    );
    assert!(
        missing.is_empty(),
        "{} unsafe blocks have no `// SAFETY:` comment on their line or the 3 above:\n  {}",
        missing.len(),
        missing.join("\n  ")
    );
}

/// Library strings that name a flag on purpose, each with why.
const FLAG_EXCEPTIONS: &[(&str, &str)] = &[(
    "host/src/discovery.rs",
    // tests/tests/loader.rs asserts this text of the loader's rejection,
    // which `oodtool plugins` lists as it is; the typed-error rewrite of
    // issue 31 moves it.
    "pass --allow-world-writable to load it anyway",
)];

#[test]
fn no_library_string_names_a_command_line_flag() {
    let root = workspace_root();
    let mut files = Vec::new();
    rust_files(&root.join("host/src"), &mut files);
    files.sort();
    let mut found = Vec::new();
    for file in &files {
        let rel = file.strip_prefix(&root).unwrap().display().to_string();
        let src = std::fs::read_to_string(file).unwrap();
        let lexed = lex(&src);
        let tests = test_modules(&lexed.code);
        for (at, text) in &lexed.strings {
            if tests.iter().any(|&(a, b)| (a..b).contains(at)) {
                continue;
            }
            let names_flag = text
                .as_bytes()
                .windows(3)
                .any(|w| w[0] == b'-' && w[1] == b'-' && w[2].is_ascii_alphabetic());
            let excepted = FLAG_EXCEPTIONS
                .iter()
                .any(|(f, phrase)| *f == rel && text.contains(phrase));
            if names_flag && !excepted {
                found.push(format!("{rel}:{}: {text:?}", line_of(&src, *at) + 1));
            }
        }
    }
    assert!(
        found.is_empty(),
        "library strings that name a CLI flag (name the field; host/cli/src/flags.rs maps it to the flag):\n  {}",
        found.join("\n  ")
    );
}

/// The module path of a file under host/src: `fit`, `filter::verbs`,
/// `world_model::encode` (a `mod.rs` is its folder's module).
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if matches!(parts.last().map(String::as_str), Some("mod" | "lib")) {
        parts.pop();
    }
    parts
}

/// The unit a circle is looked for between: a top-level module, or a
/// module of `world_model` (which holds several unrelated analyses).
fn unit_of(path: &[String]) -> Vec<String> {
    let depth = if path.first().map(String::as_str) == Some("world_model") {
        2
    } else {
        1
    };
    path.iter().take(depth).cloned().collect()
}

/// The module paths `code` names through `crate::a::b` or `super::a`
/// (braced lists included), resolved from module `me` (`is_mod_rs`: the
/// file is its module's `mod.rs`, whose `super` is one level higher).
fn references(code: &str, me: &[String], is_mod_rs: bool) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let bytes = code.as_bytes();
    for (prefix, base) in [
        ("crate::", Vec::new()),
        ("super::", {
            let mut b = me.to_vec();
            if !is_mod_rs || !b.is_empty() {
                b.pop();
            }
            b
        }),
    ] {
        let mut from = 0;
        while let Some(p) = code[from..].find(prefix) {
            let at = from + p;
            from = at + prefix.len();
            if at > 0 && is_ident(bytes[at - 1]) {
                continue;
            }
            let rest = &code[at + prefix.len()..];
            let names: Vec<&str> = if let Some(list) = rest.strip_prefix('{') {
                let end = list.find('}').unwrap_or(0);
                list[..end]
                    .split(',')
                    .map(|n| n.trim().split("::").next().unwrap_or("").trim())
                    .collect()
            } else {
                let n = rest.bytes().take_while(|&b| is_ident(b)).count();
                vec![&rest[..n]]
            };
            for name in names.into_iter().filter(|n| !n.is_empty() && *n != "self") {
                let mut path = base.clone();
                path.push(name.to_owned());
                if prefix == "crate::" {
                    // The second level matters inside world_model.
                    let n = rest
                        .bytes()
                        .take_while(|&b| is_ident(b) || b == b':')
                        .count();
                    path = rest[..n]
                        .split("::")
                        .filter(|s| !s.is_empty())
                        .map(str::to_owned)
                        .collect();
                }
                out.push(path);
            }
        }
    }
    out
}

#[test]
fn no_two_modules_of_the_library_import_each_other_in_a_circle() {
    use std::collections::{BTreeMap, BTreeSet};
    let src = workspace_root().join("host/src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let modules: BTreeSet<Vec<String>> = files.iter().map(|f| module_of(&src, f)).collect();
    let units: BTreeSet<Vec<String>> = modules
        .iter()
        .filter(|m| !m.is_empty())
        .map(|m| unit_of(m))
        .collect();
    let mut edges: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for f in &files {
        let me = module_of(&src, f);
        if me.is_empty() {
            continue;
        }
        let lexed = lex(&std::fs::read_to_string(f).unwrap());
        let mut code = lexed.code.clone();
        for (a, b) in test_modules(&lexed.code) {
            code.replace_range(a..b, &" ".repeat(b - a));
        }
        let is_mod_rs = f.file_name().is_some_and(|n| n == "mod.rs");
        let from = unit_of(&me);
        for r in references(&code, &me, is_mod_rs) {
            let to = unit_of(&r);
            let nested = to.starts_with(&from) || from.starts_with(&to);
            if !nested && units.contains(&to) {
                edges.entry(from.clone()).or_default().insert(to);
            }
        }
    }
    // A circle is a pair of units each reachable from the other.
    let reach = |a: &Vec<String>| {
        let mut seen = BTreeSet::new();
        let mut todo = vec![a.clone()];
        while let Some(x) = todo.pop() {
            for y in edges.get(&x).into_iter().flatten() {
                if seen.insert(y.clone()) {
                    todo.push(y.clone());
                }
            }
        }
        seen
    };
    let mut circles = Vec::new();
    for a in &units {
        for b in reach(a) {
            if a < &b && reach(&b).contains(a) {
                circles.push(format!("{} <-> {}", a.join("::"), b.join("::")));
            }
        }
    }
    assert!(edges.len() > 5, "the import graph was read: {edges:?}");
    assert!(
        circles.is_empty(),
        "modules that import each other in a circle:\n{}",
        circles.join("\n")
    );
}

#[test]
fn the_lexer_sees_code_comments_and_literals_apart() {
    let src = r####"
// unsafe { in a comment }
/* unsafe { nested /* block */ } */
let a = "unsafe { in a string } --flag";
let b = r#"raw "--raw" unsafe {"#;
let c = '"'; let d = '\''; fn f<'a>(x: &'a str) {}
// SAFETY: covered
let e = unsafe { 1 };
let g = unsafe { 2 };
#[cfg(test)]
mod tests { const T: &str = "--in-a-test"; }
"####;
    let lexed = lex(src);
    let strings: Vec<&str> = lexed.strings.iter().map(|(_, s)| s.as_str()).collect();
    assert_eq!(
        strings,
        [
            "unsafe { in a string } --flag",
            "raw \"--raw\" unsafe {",
            "--in-a-test"
        ]
    );
    assert_eq!(unsafe_blocks(src), [(7, true), (8, true)]);
    let tests = test_modules(&lexed.code);
    assert_eq!(tests.len(), 1);
    assert!(tests[0].0 < lexed.strings[2].0 && lexed.strings[2].0 < tests[0].1);
    let far = "// SAFETY: far above\n\n\n\n\nunsafe { 0 }\n";
    assert_eq!(unsafe_blocks(far), [(5, false)]);
}
