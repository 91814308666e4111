//! The WGSL templates' header comments name the Rust code each kernel mirrors
//! (`Mirrors CpuExecutor::run_level ...`, `rules::SplitSearch`, `plan::plan_level`); those names
//! are how a reader finds the CPU twin of a kernel, so every one of them must exist.

use std::path::{Path, PathBuf};

/// The crates whose items a header may name, by their Rust name and source folder.
const CRATES: [(&str, &str); 4] = [
    ("sahbvh_kernels", "kernel-src/src"),
    ("sahbvh_cpu", "cpu-backend/src"),
    ("sahbvh_codegen", "codegen/src"),
    ("sahbvh", "runtime/src"),
];

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn files_under(dir: &Path, ext: &str, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.unwrap().path();
        if path.is_dir() {
            files_under(&path, ext, out);
        } else if path.to_string_lossy().ends_with(ext) {
            out.push(path);
        }
    }
}

/// One Rust source file: its crate, its path relative to the crate's source folder, its text.
struct Source {
    krate: &'static str,
    rel: String,
    text: String,
}

fn sources() -> Vec<Source> {
    let mut out = Vec::new();
    for (krate, dir) in CRATES {
        let root = workspace().join(dir);
        let mut files = Vec::new();
        files_under(&root, ".rs", &mut files);
        for f in files {
            out.push(Source {
                krate,
                rel: f
                    .strip_prefix(&root)
                    .unwrap()
                    .to_string_lossy()
                    .replace('\\', "/"),
                text: std::fs::read_to_string(&f).unwrap(),
            });
        }
    }
    out
}

/// The leading comment lines of a template (tera tags before them skipped), without `//`.
fn header(template: &str) -> String {
    let mut lines = Vec::new();
    for line in template.lines() {
        let t = line.trim();
        if let Some(c) = t.strip_prefix("//") {
            lines.push(c.trim());
        } else if t.starts_with("{%") || t.starts_with("{#") || (t.is_empty() && lines.is_empty()) {
            continue;
        } else {
            break;
        }
    }
    lines.join(" ")
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Every Rust path of two or more segments (`a::b`, `A::b::C`) in `text`.
fn rust_paths(text: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(start) = rest.find(|c: char| c.is_ascii_alphabetic() || c == '_') {
        rest = &rest[start..];
        let mut segs = Vec::new();
        loop {
            let end = rest.find(|c: char| !is_ident(c)).unwrap_or(rest.len());
            segs.push(rest[..end].to_owned());
            rest = &rest[end..];
            match rest.strip_prefix("::") {
                Some(r) if r.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_') => rest = r,
                _ => break,
            }
        }
        if segs.len() > 1 {
            out.push(segs);
        }
    }
    out
}

/// Whether `word` occurs in `text` as a whole word right after `prefix` (`"fn "`).
fn has_item(text: &str, prefix: &str, word: &str) -> bool {
    let pat = format!("{prefix}{word}");
    text.match_indices(&pat).any(|(i, _)| {
        let before = text[..i].chars().next_back();
        let after = text[i + pat.len()..].chars().next();
        !before.is_some_and(is_ident) && !after.is_some_and(is_ident)
    })
}

/// The brace-delimited block that starts at the first `{` at or after `from`.
fn block(text: &str, from: usize) -> &str {
    let Some(open) = text[from..].find('{').map(|i| from + i) else {
        return "";
    };
    let mut depth = 0;
    for (i, c) in text[open..].char_indices() {
        match c {
            '{' => depth += 1,
            '}' => {
                depth -= 1;
                if depth == 0 {
                    return &text[open..=open + i];
                }
            }
            _ => {}
        }
    }
    &text[open..]
}

/// A place names can be defined in: a module's files, an `impl` block, an `enum`'s body.
enum Scope<'a> {
    Items(&'a str),
    Variants(&'a str),
}

/// The type an `impl` line is for (`impl<'m> LevelExecutor for CpuExecutor<'m> {` ->
/// `CpuExecutor`), if the line starts an impl.
fn impl_target(line: &str) -> Option<&str> {
    let mut rest = line.trim().strip_prefix("impl")?;
    if rest.starts_with('<') {
        let mut depth = 0;
        let end = rest.char_indices().find_map(|(i, c)| {
            match c {
                '<' => depth += 1,
                '>' => depth -= 1,
                _ => {}
            }
            (depth == 0).then_some(i)
        })?;
        rest = &rest[end + 1..];
    } else if !rest.starts_with(' ') {
        return None;
    }
    let words: Vec<&str> = rest.split_whitespace().collect();
    let target = match words.iter().position(|&w| w == "for") {
        Some(i) => *words.get(i + 1)?,
        None => *words.first()?,
    };
    let target = target.split('<').next()?;
    Some(target.rsplit("::").next().unwrap_or(target))
}

/// Where the children of path segment `seg` are defined.
fn scopes<'a>(seg: &str, sources: &'a [Source]) -> Vec<Scope<'a>> {
    let mut out = Vec::new();
    for s in sources {
        let file = s.rel.rsplit('/').next().unwrap_or(&s.rel);
        let in_module = file == format!("{seg}.rs") || s.rel.starts_with(&format!("{seg}/"));
        if s.krate == seg || in_module {
            out.push(Scope::Items(&s.text));
        }
        let mut offset = 0;
        for line in s.text.split_inclusive('\n') {
            if impl_target(line) == Some(seg) {
                out.push(Scope::Items(block(&s.text, offset)));
            }
            let item = line
                .trim_start()
                .trim_start_matches("pub(crate) ")
                .trim_start_matches("pub ");
            if item
                .strip_prefix("enum ")
                .is_some_and(|r| r.starts_with(seg) && !r[seg.len()..].starts_with(is_ident))
            {
                out.push(Scope::Variants(block(&s.text, offset)));
            }
            offset += line.len();
        }
    }
    out
}

fn defines(scope: &Scope, name: &str) -> bool {
    const ITEMS: [&str; 9] = [
        "fn ", "struct ", "enum ", "trait ", "const ", "type ", "mod ", "static ", "pub use ",
    ];
    match scope {
        Scope::Items(text) => {
            ITEMS.iter().any(|p| has_item(text, p, name))
                || text.lines().any(|l| {
                    l.trim_start().starts_with("pub use ")
                        && l.split(|c: char| !is_ident(c)).any(|w| w == name)
                })
        }
        Scope::Variants(text) => text.lines().any(|l| {
            let l = l.trim_start();
            l.starts_with(name) && !l[name.len()..].starts_with(is_ident)
        }),
    }
}

#[test]
fn every_template_header_names_rust_code_that_exists() {
    let sources = sources();
    let mut templates = Vec::new();
    files_under(
        &workspace().join("kernel-src/templates"),
        ".tera",
        &mut templates,
    );
    templates.sort();
    let mut checked = 0;
    let mut broken = Vec::new();
    for t in &templates {
        let text = std::fs::read_to_string(t).unwrap();
        for path in rust_paths(&header(&text)) {
            checked += 1;
            let missing = path
                .windows(2)
                .find(|w| !scopes(&w[0], &sources).iter().any(|s| defines(s, &w[1])));
            if let Some(w) = missing {
                broken.push(format!(
                    "{}: `{}` (no `{}` in `{}`)",
                    t.strip_prefix(workspace()).unwrap_or(t).display(),
                    path.join("::"),
                    w[1],
                    w[0]
                ));
            }
        }
    }
    assert!(
        checked >= 20,
        "only {checked} Rust paths found in the template headers: is the header parser broken?"
    );
    assert!(
        broken.is_empty(),
        "template headers name code that does not exist:\n{}",
        broken.join("\n")
    );
}

#[test]
fn the_header_check_rejects_a_wrong_pointer() {
    let sources = sources();
    let resolves = |path: &str| {
        let segs: Vec<&str> = path.split("::").collect();
        segs.windows(2)
            .all(|w| scopes(w[0], &sources).iter().any(|s| defines(s, w[1])))
    };
    assert!(resolves("CpuExecutor::run_level"));
    assert!(resolves("rules::SplitSearch"));
    assert!(resolves("Tier::Large"));
    assert!(resolves("sahbvh_kernels::layout::ordered_key"));
    // A free function is not a method, and a misspelt name is not a name.
    assert!(!resolves("CpuExecutor::bin_refs"));
    assert!(!resolves("rules::SplitSerch"));
    assert!(!resolves("Tier::Huge"));
}
