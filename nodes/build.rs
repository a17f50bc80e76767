//! Code fingerprints for the cache (issue 13): every node's cache key includes a hash of the source of the module
//! that defines it and of every crate module that module uses, transitively. A change to a node's code changes its
//! key, so an old `.t4d-cache/` can never serve a result from before the change, and no manual VERSION bump can
//! be forgotten.
//!
//! The hash is taken over *normalised* source: comments, whitespace and `#[cfg(test)]` items are dropped, so
//! editing a doc comment or a unit test does not invalidate anyone's cache.
//!
//! Output: `$OUT_DIR/code_fingerprints.rs` with `CODE_FINGERPRINTS: &[(&str, [u8; 32])]`, one row per top-level
//! module of `src/` (a `foo.rs` file and its `foo/` folder together).

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

fn main() {
    let src = Path::new("src");
    println!("cargo:rerun-if-changed=src");
    let modules = match top_level_modules(src) {
        Ok(m) => m,
        Err(e) => {
            println!("cargo:warning=code fingerprints: cannot list src/: {e}");
            BTreeMap::new()
        }
    };
    // Normalised text and direct uses per module.
    let mut text: BTreeMap<String, Vec<(String, String)>> = BTreeMap::new();
    let mut uses: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (name, files) in &modules {
        let mut t = Vec::new();
        let mut u = BTreeSet::new();
        for f in files {
            let raw = fs::read_to_string(f).unwrap_or_default();
            let norm = normalise(&raw);
            for m in crate_uses(&norm) {
                if m != *name {
                    u.insert(m);
                }
            }
            t.push((f.to_string_lossy().replace('\\', "/"), norm));
        }
        text.insert(name.clone(), t);
        uses.insert(name.clone(), u);
    }
    let mut out = String::from(
        "/// (top-level module, blake3 of its normalised source and of every module it uses, transitively)\n\
         pub const CODE_FINGERPRINTS: &[(&str, [u8; 32])] = &[\n",
    );
    for name in modules.keys() {
        // Transitive closure; a name that is not a module (an item of lib.rs) pulls in lib.rs.
        let mut seen = BTreeSet::new();
        let mut todo = vec![name.clone()];
        while let Some(m) = todo.pop() {
            let m = if modules.contains_key(&m) {
                m
            } else {
                "lib".to_string()
            };
            if !seen.insert(m.clone()) {
                continue;
            }
            if let Some(u) = uses.get(&m) {
                todo.extend(u.iter().cloned());
            }
        }
        let mut h = blake3::Hasher::new();
        for m in &seen {
            for (path, norm) in text.get(m).map(Vec::as_slice).unwrap_or(&[]) {
                h.update(&(path.len() as u64).to_le_bytes());
                h.update(path.as_bytes());
                h.update(&(norm.len() as u64).to_le_bytes());
                h.update(norm.as_bytes());
            }
        }
        let d = h.finalize();
        out.push_str(&format!("    ({name:?}, {:?}),\n", d.as_bytes()));
    }
    out.push_str("];\n");
    let dest = PathBuf::from(std::env::var("OUT_DIR").unwrap_or_else(|_| ".".into()))
        .join("code_fingerprints.rs");
    if let Err(e) = fs::write(&dest, out) {
        println!(
            "cargo:warning=code fingerprints: cannot write {}: {e}",
            dest.display()
        );
    }
}

/// `name → files`: `src/foo.rs` and everything under `src/foo/` form module `foo`; `src/lib.rs` is `lib`.
/// `src/bin/` is no node's code (binaries; the t4d-graph CLI lived there before it moved to the `t4d-cli` crate,
/// `cli/`, and was never part of a fingerprint).
fn top_level_modules(src: &Path) -> std::io::Result<BTreeMap<String, Vec<PathBuf>>> {
    let mut out: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
    for e in fs::read_dir(src)? {
        let p = e?.path();
        let Some(stem) = p.file_stem().map(|s| s.to_string_lossy().into_owned()) else {
            continue;
        };
        if p.is_dir() {
            if stem == "bin" {
                continue;
            }
            let mut files = Vec::new();
            rs_files(&p, &mut files)?;
            out.entry(stem).or_default().extend(files);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.entry(stem).or_default().push(p);
        }
    }
    for files in out.values_mut() {
        files.retain(|f| !is_test_module_file(f));
        files.sort();
    }
    Ok(out)
}

/// Whether `f` is a `tests.rs` that its parent module declares as `#[cfg(test)] mod tests;` (a unit-test file:
/// like a `#[cfg(test)]` item, no node's code). The parent is `dir/mod.rs`, or `dir.rs` beside the folder.
fn is_test_module_file(f: &Path) -> bool {
    if f.file_name().is_none_or(|n| n != "tests.rs") {
        return false;
    }
    let Some(dir) = f.parent() else {
        return false;
    };
    [dir.join("mod.rs"), dir.with_extension("rs")]
        .iter()
        .filter_map(|p| fs::read_to_string(p).ok())
        .any(|text| declares_test_module(&text))
}

/// Whether module source declares its `tests` module out of line under `#[cfg(test)]`.
pub fn declares_test_module(src: &str) -> bool {
    let flat: String = strip_comments(src)
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    flat.contains("#[cfg(test)] mod tests;") || flat.contains("#[cfg(test)] pub(crate) mod tests;")
}

fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for e in fs::read_dir(dir)? {
        let p = e?.path();
        if p.is_dir() {
            rs_files(&p, out)?;
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
    Ok(())
}

/// The first path segment after every `crate::`, including each member of a `crate::{a, b::c}` group.
pub fn crate_uses(src: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = src;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        let r = rest.trim_start();
        if let Some(group) = r.strip_prefix('{') {
            // Top-level members of the group: identifiers after `{` or `,` at depth 0.
            let mut depth = 0usize;
            let mut expect_ident = true;
            let mut cur = String::new();
            for c in group.chars() {
                match c {
                    '{' => {
                        depth += 1;
                        expect_ident = false;
                    }
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => expect_ident = true,
                    c if expect_ident && (c.is_alphanumeric() || c == '_') => cur.push(c),
                    _ => {
                        if !cur.is_empty() {
                            out.insert(std::mem::take(&mut cur));
                        }
                        if !c.is_whitespace() {
                            expect_ident = false;
                        }
                    }
                }
            }
            if !cur.is_empty() {
                out.insert(cur);
            }
        } else {
            let id: String = r
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !id.is_empty() {
                out.insert(id);
            }
        }
    }
    out
}

/// Source without comments, `#[cfg(test)]` items and insignificant whitespace (string literals kept verbatim).
pub fn normalise(src: &str) -> String {
    let stripped = strip_comments(src);
    let no_tests = strip_cfg_test(&stripped);
    // Collapse whitespace runs to one space (outside literals this is insignificant for a fingerprint).
    let mut out = String::with_capacity(no_tests.len());
    let mut last_space = true;
    for c in no_tests.chars() {
        if c.is_whitespace() {
            if !last_space {
                out.push(' ');
                last_space = true;
            }
        } else {
            out.push(c);
            last_space = false;
        }
    }
    out.trim_end().to_string()
}

/// Removes `//…` and `/*…*/` comments, keeping string and char literals intact.
fn strip_comments(src: &str) -> String {
    let b: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        let next = b.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < b.len() && b[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let mut depth = 0usize;
            while i < b.len() {
                if b[i] == '/' && b.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if b[i] == '*' && b.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
            out.push(' ');
        } else if c == '"'
            || (c == 'r' && (next == Some('"') || next == Some('#')) && raw_start(&b, i))
        {
            let end = literal_end(&b, i);
            out.extend(&b[i..end]);
            i = end;
        } else if c == '\'' {
            // A char literal ('x', '\n', '\u{..}') or a lifetime ('a): copy a literal whole.
            let end = if next == Some('\\') {
                b[i + 2..]
                    .iter()
                    .position(|&x| x == '\'')
                    .map(|p| i + 3 + p)
            } else if b.get(i + 2) == Some(&'\'') {
                Some(i + 3)
            } else {
                None
            };
            let end = end.unwrap_or(i + 1).min(b.len());
            out.extend(&b[i..end]);
            i = end;
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

/// Whether `r` at `i` starts a raw string (`r"`, `r#"`), not an identifier ending in r.
fn raw_start(b: &[char], i: usize) -> bool {
    let prev_ident = i > 0 && (b[i - 1].is_alphanumeric() || b[i - 1] == '_');
    if prev_ident {
        return false;
    }
    let mut j = i + 1;
    while j < b.len() && b[j] == '#' {
        j += 1;
    }
    b.get(j) == Some(&'"')
}

/// End (exclusive) of the string literal starting at `i` (`"…"` or `r#"…"#`).
fn literal_end(b: &[char], i: usize) -> usize {
    if b[i] == '"' {
        let mut j = i + 1;
        while j < b.len() {
            match b[j] {
                '\\' => j += 2,
                '"' => return j + 1,
                _ => j += 1,
            }
        }
        return b.len();
    }
    let mut j = i + 1;
    let mut hashes = 0;
    while j < b.len() && b[j] == '#' {
        hashes += 1;
        j += 1;
    }
    j += 1; // the opening quote
    while j < b.len() {
        if b[j] == '"' && (0..hashes).all(|k| b.get(j + 1 + k) == Some(&'#')) {
            return j + 1 + hashes;
        }
        j += 1;
    }
    b.len()
}

/// Removes every `#[cfg(test)]` item (a `mod … { … }` block, or an item up to its `;` or closing brace).
fn strip_cfg_test(src: &str) -> String {
    let mut out = String::with_capacity(src.len());
    let mut rest = src;
    while let Some(i) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..i]);
        let after = &rest[i + "#[cfg(test)]".len()..];
        rest = skip_item(after);
    }
    out.push_str(rest);
    out
}

/// Skips one item: up to the first `;` at brace depth 0, or to the brace that closes the first `{`.
/// Literals were left in by `strip_comments`; braces inside them are rare enough to accept a longer skip.
fn skip_item(s: &str) -> &str {
    let mut depth = 0usize;
    let mut in_str = false;
    let mut esc = false;
    for (i, c) in s.char_indices() {
        if in_str {
            match (esc, c) {
                (true, _) => esc = false,
                (false, '\\') => esc = true,
                (false, '"') => in_str = false,
                _ => {}
            }
            continue;
        }
        match c {
            '"' => in_str = true,
            '{' => depth += 1,
            '}' => {
                depth = depth.saturating_sub(1);
                if depth == 0 {
                    return &s[i + 1..];
                }
            }
            ';' if depth == 0 => return &s[i + 1..],
            _ => {}
        }
    }
    ""
}
