//! The `ria` binary as a user runs it.

use std::process::Command;

fn ria(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_ria")).args(args).output().expect("run ria");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn gradcheck_prints_a_passing_row_for_every_op_and_block() {
    let (ok, stdout, stderr) = ria(&["gradcheck", "--cases", "2"]);
    assert!(ok, "gradcheck failed:\n{stdout}\n{stderr}");
    for kind in ria::gradcheck::all_checks() {
        let row = stdout
            .lines()
            .find(|l| l.starts_with(kind.name) && l[kind.name.len()..].starts_with(' '))
            .unwrap_or_else(|| panic!("no row for {}:\n{stdout}", kind.name));
        assert!(row.contains(" pass "), "row for {} does not pass: {row}", kind.name);
    }
    assert!(stdout.contains("all passed"));
}

#[test]
fn gradcheck_refuses_zero_cases_and_unknown_filters() {
    let (ok, _, stderr) = ria(&["gradcheck", "--cases", "0"]);
    assert!(!ok && stderr.contains("--cases must be at least 1"), "{stderr}");
    let (ok, _, stderr) = ria(&["gradcheck", "--only", "no such op"]);
    assert!(!ok && stderr.contains("no check's name contains"), "{stderr}");
    let (ok, _, stderr) = ria(&["--threads", "0", "gradcheck"]);
    assert!(!ok && stderr.contains("--threads must be at least 1"), "{stderr}");
}
