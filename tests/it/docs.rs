//! The docs cannot go stale: every ```` ```console ```` block of docs/tour.md, README.md
//! and docs/usage.md is run, and its output compared with what the doc shows.
//!
//! A block holds commands, each on a line beginning with `$ `, each followed by the
//! output it prints (stdout and stderr as a terminal shows them, merged). The commands of
//! one document run in order, through `sh`, in one fresh folder of their own (so a step
//! can use what an earlier one made), with `weights/` of the repository linked into it
//! and this build's `ria` first on the PATH. In the expected output, `[..]` stands for
//! any text within a line (times, paths) and a line `...` for any number of lines. A
//! command must succeed, unless its expected output holds a line beginning with `error:`.
//!
//! A runner of its own rather than trycmd's Markdown mode: the tour's commands build on
//! one another in one folder and read the repository's `weights/`, where trycmd gives
//! each file a sandbox made from `.in`/`.out` folders beside it; and the matching needs
//! only the two wildcards above.

use std::path::Path;
use std::process::Command;

struct Example {
    /// The line of the doc the command is on (1-based).
    line: usize,
    command: String,
    expected: Vec<String>,
}

/// The commands of the console blocks of a Markdown text, with their expected output.
fn examples(markdown: &str) -> Vec<Example> {
    let mut out: Vec<Example> = Vec::new();
    let mut inside = false;
    for (i, line) in markdown.lines().enumerate() {
        if !inside {
            inside = line.trim_start() == "```console";
            continue;
        }
        if line.trim_start().starts_with("```") {
            inside = false;
        } else if let Some(cmd) = line.strip_prefix("$ ") {
            out.push(Example { line: i + 1, command: cmd.to_string(), expected: Vec::new() });
        } else if let Some(last) = out.last_mut() {
            last.expected.push(line.trim_end().to_string());
        }
    }
    // Blank lines before the next command or the block's end are layout, not output.
    for ex in &mut out {
        while ex.expected.last().is_some_and(|l| l.is_empty()) {
            ex.expected.pop();
        }
    }
    out
}

/// Whether `line` matches `pattern`, where `[..]` stands for any text.
fn line_matches(pattern: &str, line: &str) -> bool {
    let mut parts = pattern.split("[..]");
    let first = parts.next().unwrap_or("");
    let Some(mut rest) = line.strip_prefix(first) else { return false };
    let parts: Vec<&str> = parts.collect();
    for (k, part) in parts.iter().enumerate() {
        if k + 1 == parts.len() {
            return rest.ends_with(part);
        }
        match rest.find(part) {
            Some(at) => rest = &rest[at + part.len()..],
            None => return false,
        }
    }
    rest.is_empty()
}

/// Whether the output lines match the expected ones, where a line `...` stands for any
/// number of lines.
fn lines_match(expected: &[String], actual: &[&str]) -> bool {
    match expected.split_first() {
        None => actual.is_empty(),
        Some((first, rest)) if first == "..." => (0..=actual.len()).any(|skip| lines_match(rest, &actual[skip..])),
        Some((first, rest)) => {
            actual.split_first().is_some_and(|(a, more)| line_matches(first, a) && lines_match(rest, more))
        }
    }
}

/// Runs every example of `doc` (relative to the repository) in a fresh folder.
fn run_doc(doc: &str) -> usize {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join(doc)).unwrap();
    let examples = examples(&text);
    let work = super::common::fresh_dir(&format!("docs-{}", doc.replace('/', "-")));
    let bin = work.join(".bin");
    std::fs::create_dir_all(&bin).unwrap();
    std::os::unix::fs::symlink(super::common::binary(), bin.join("ria")).unwrap();
    std::os::unix::fs::symlink(root.join("weights"), work.join("weights")).unwrap();
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default());
    let mut failures = Vec::new();
    for ex in &examples {
        let o = Command::new("sh")
            .arg("-c")
            .arg(format!("{} 2>&1", ex.command))
            .current_dir(&work)
            .env("PATH", &path)
            .env_remove("RIA_THREADS")
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        let mut actual: Vec<&str> = text.lines().map(str::trim_end).collect();
        while actual.last().is_some_and(|l| l.is_empty()) {
            actual.pop();
        }
        let expects_error = ex.expected.iter().any(|l| l.starts_with("error:"));
        if o.status.success() == expects_error {
            failures.push(format!("{doc}:{}: `{}` exited with {}:\n{text}", ex.line, ex.command, o.status));
        } else if !lines_match(&ex.expected, &actual) {
            failures.push(format!(
                "{doc}:{}: `{}` printed\n{text}\nwhere the doc shows\n{}",
                ex.line,
                ex.command,
                ex.expected.join("\n")
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
    std::fs::remove_dir_all(&work).unwrap();
    examples.len()
}

#[test]
fn the_matcher_takes_wildcards_within_and_across_lines() {
    assert!(line_matches("trained in [..] s", "trained in 3.2 s"));
    assert!(line_matches("[..]", "anything"));
    assert!(line_matches("a[..]b[..]c", "a-b-c"));
    assert!(!line_matches("a[..]b", "a-c"));
    assert!(!line_matches("exact", "exact, and more"));
    let exp = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    assert!(lines_match(&exp(&["first", "...", "last"]), &["first", "x", "y", "last"]));
    assert!(lines_match(&exp(&["first", "...", "last"]), &["first", "last"]));
    assert!(!lines_match(&exp(&["first", "last"]), &["first", "x", "last"]));
    assert!(!lines_match(&exp(&["first"]), &["first", "more"]));
    let ex = examples("text\n```console\n$ ria a\nout 1\n\n$ ria b\n```\n$ not a command\n");
    assert_eq!(ex.iter().map(|e| (e.line, e.command.as_str())).collect::<Vec<_>>(), [(3, "ria a"), (6, "ria b")]);
    assert_eq!(ex[0].expected, ["out 1"]);
}

/// docs/tour.md, README.md and docs/usage.md: each example's output is what the doc shows.
#[test]
fn the_docs_examples_print_what_the_docs_show() {
    let tour = run_doc("docs/tour.md");
    assert!(tour >= 10, "the tour has {tour} commands");
    for doc in ["README.md", "docs/usage.md"] {
        run_doc(doc);
    }
}
