//! The product speaks of what it does now. The README, `docs/`, the crate READMEs, the committed
//! configs' comments, and the comments and string literals of the crates' and programs' sources
//! (rustdoc, `--help`, error messages) say what the software does and reaches; how it got there
//! lives in git. This test fails on wording that tells the development's history: counts of
//! working periods, tracker numbers, dates of work, "until now".

use std::path::{Path, PathBuf};

/// Phrases that tell history, matched case-insensitively at the start of a word.
const HISTORY: &[&str] = &[
    "session",
    "issue's",
    "commit history",
    "until now",
    "used to be",
    "it used to",
    "was the default",
    "previously",
    "when this was written",
    "at the time of writing",
];

/// Phrases that contain a flagged one but name something else: the onnxruntime object of
/// that name.
const ALLOWED: &[&str] = &["onnxruntime session"];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// Where a phrase of [`HISTORY`], an issue number (`issue 12`, `issue #12`) or a date
/// (`2026-12-13`) begins a word of `text`; what is found, for the message.
fn history_in(text: &str) -> Vec<String> {
    let mut cleaned = text.to_lowercase();
    for allowed in ALLOWED {
        cleaned = cleaned.replace(allowed, &" ".repeat(allowed.len()));
    }
    let bytes = cleaned.as_bytes();
    let word_start = |i: usize| i == 0 || !bytes[i - 1].is_ascii_alphanumeric();
    let mut found = Vec::new();
    for phrase in HISTORY {
        for (i, _) in cleaned.match_indices(phrase) {
            if word_start(i) {
                found.push(format!("\"{phrase}\""));
            }
        }
    }
    for (i, _) in cleaned.match_indices("issue") {
        let after = &cleaned[i + "issue".len()..];
        let number = after.trim_start_matches([' ', '#']);
        if word_start(i) && number.len() < after.len() && number.starts_with(|c: char| c.is_ascii_digit()) {
            found.push("an issue number".into());
        }
    }
    // `d` stands for any digit.
    let is_date =
        |w: &[u8]| w.iter().zip(b"20dd-dd-dd").all(|(&c, &p)| if p == b'd' { c.is_ascii_digit() } else { c == p });
    for (i, window) in bytes.windows(10).enumerate() {
        if word_start(i) && is_date(window) {
            found.push(format!("the date {}", &cleaned[i..i + 10]));
        }
    }
    found
}

/// The comments and string literals of one line of Rust (what rustdoc, `--help` and error
/// messages are made of), with the code between them left out. A string that spans lines is
/// followed by `in_string`.
fn prose_of_rust(line: &str, in_string: &mut bool) -> String {
    let mut prose = String::new();
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        if *in_string {
            match c {
                '\\' => {
                    chars.next();
                }
                '"' => {
                    *in_string = false;
                    prose.push(' ');
                }
                _ => prose.push(c),
            }
        } else {
            match c {
                '/' if chars.peek() == Some(&'/') => {
                    chars.next();
                    prose.extend(chars);
                    break;
                }
                '"' => *in_string = true,
                // A character literal: '"' or '\'' must not open a string.
                '\'' => {
                    let rest: String = chars.clone().take(3).collect();
                    if rest.starts_with("\"'") || rest.starts_with("\\'") || rest.starts_with("\\\"") {
                        let skip = if rest.starts_with('\\') { 3 } else { 2 };
                        for _ in 0..skip {
                            chars.next();
                        }
                    }
                }
                _ => {}
            }
        }
    }
    prose
}

/// Every file the check reads: Markdown, committed configs and scripts whole, the prose of Rust
/// sources outside tests.
fn product_files() -> Vec<PathBuf> {
    let root = root();
    let mut files = vec![root.join("README.md")];
    let mut stack = vec![root.join("docs"), root.join("examples/configs"), root.join("scripts"), root.join("bench")];
    for entry in std::fs::read_dir(&root).unwrap() {
        let dir = entry.unwrap().path();
        if dir.is_dir() {
            if dir.join("README.md").is_file() {
                files.push(dir.join("README.md"));
            }
            for sources in ["src", "examples", "benches", "bench", "tools"] {
                if dir.join(sources).is_dir() {
                    stack.push(dir.join(sources));
                }
            }
        }
    }
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else if matches!(path.extension().and_then(|e| e.to_str()), Some("md" | "toml" | "rs" | "sh" | "py"))
                || is_script(&path)
            {
                files.push(path);
            }
        }
    }
    files.sort();
    files.dedup();
    files
}

/// A file without an extension that starts with `#!` (`scripts/test`).
fn is_script(path: &Path) -> bool {
    path.extension().is_none() && std::fs::read(path).is_ok_and(|b| b.starts_with(b"#!"))
}

#[test]
fn the_product_tells_no_development_history() {
    let root = root();
    let files = product_files();
    assert!(files.iter().any(|f| f.ends_with("docs/results.md")), "docs/results.md is not among {files:?}");
    assert!(files.iter().any(|f| f.ends_with("minav-core/src/lib.rs")));
    assert!(
        files.iter().any(|f| f.ends_with("scripts/test")) && files.iter().any(|f| f.ends_with("minav-rl/bench/ab.sh"))
    );
    let mut wrong = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        let rust = file.extension().is_some_and(|e| e == "rs");
        let mut in_string = false;
        for (n, line) in text.lines().enumerate() {
            let prose = if rust { prose_of_rust(line, &mut in_string) } else { line.to_string() };
            for what in history_in(&prose) {
                let shown = file.strip_prefix(&root).unwrap().display();
                wrong.push(format!("{shown}:{}: {what}: {}", n + 1, line.trim()));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "{} lines tell the development's history (say what the software does now; history lives in git):\n{}",
        wrong.len(),
        wrong.join("\n")
    );
}

#[test]
fn the_check_finds_history_and_passes_the_present() {
    assert_eq!(history_in("since the thirtieth session").len(), 1);
    assert_eq!(history_in("Sessions 3 and 4").len(), 1);
    assert_eq!(history_in("see issue 46, or issue #7").len(), 2);
    assert_eq!(history_in("Measured 2026-12-13 on").len(), 1);
    assert_eq!(history_in("The defaults until now").len(), 1);
    assert!(history_in("creating an onnxruntime session").is_empty());
    assert!(history_in("the obsession of possession; issues with 2 m; 120-20-10").is_empty());
    assert!(history_in("the actor, the only network used to act").is_empty());

    let mut in_string = false;
    assert_eq!(
        prose_of_rust(r#"let session = x.session; // a "sessions" note"#, &mut in_string),
        r#" a "sessions" note"#
    );
    assert_eq!(prose_of_rust(r#"f('"', "an error", session)"#, &mut in_string).trim(), "an error");
    assert_eq!(prose_of_rust(r#"let s = "a string that"#, &mut in_string), "a string that");
    assert!(in_string);
    assert_eq!(prose_of_rust(r#"goes on"; let session = 1;"#, &mut in_string).trim(), "goes on");
    assert!(!in_string);
}

/// The numbers of a Markdown text: runs of digits with an optional decimal part.
fn numbers(text: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut current = String::new();
    for c in text.chars().chain(std::iter::once(' ')) {
        if c.is_ascii_digit() || (c == '.' && !current.is_empty() && !current.contains('.')) {
            current.push(c);
        } else if !current.is_empty() {
            found.push(current.trim_end_matches('.').to_string());
            current.clear();
        }
    }
    found
}

/// The section of `markdown` from the `## ` heading that begins with `heading` to the next.
fn section<'a>(markdown: &'a str, heading: &str) -> &'a str {
    let start = markdown.find(&format!("\n## {heading}")).unwrap_or_else(|| panic!("no section \"{heading}\""));
    let rest = &markdown[start + 1..];
    let end = rest[3..].find("\n## ").map_or(rest.len(), |e| e + 3);
    &rest[..end]
}

#[test]
fn every_number_of_the_readme_results_is_in_the_results_page_with_its_command() {
    let root = root();
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let results = std::fs::read_to_string(root.join("docs/results.md")).unwrap();
    let table: String = section(&readme, "Results").lines().filter(|l| l.starts_with('|')).collect();
    let evidence = section(&results, "What the committed configurations reach");
    let known = numbers(evidence);
    let missing: Vec<String> = numbers(&table).into_iter().filter(|n| !known.contains(n)).collect();
    assert!(
        missing.is_empty(),
        "numbers of the README's results table that docs/results.md's \"What the committed configurations reach\" does not give: {missing:?}"
    );
    assert!(numbers(&table).len() > 20, "the README's results table holds too few numbers: {table}");
    for command in ["--example quickstart -- --out", "--odometry go2", "--recipe method", "recipe-8h-localized.toml"] {
        assert!(evidence.contains(command), "docs/results.md's summary has no command with {command}");
    }
}

#[test]
fn numbers_are_read_as_written() {
    assert_eq!(
        numbers("83.5 / 88.5% in 12.2 min, 1,200 runs; `random:rooms:1`."),
        ["83.5", "88.5", "12.2", "1", "200", "1"]
    );
}
