//! The one integration test. Cargo builds the `ria` binary for `cargo test` only when an
//! integration test is selected, and the command-line tests (tests/it, compiled into the
//! library's unit-test harness) run that binary: this test is what makes the build
//! include it, and it checks that the binary starts and names its version.

use std::process::Command;

#[test]
fn the_binary_starts_and_names_its_version() {
    let out = Command::new(env!("CARGO_BIN_EXE_ria")).arg("--version").output().expect("run ria");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(text.trim(), format!("ria {}", env!("CARGO_PKG_VERSION")));
}
