//! End-to-end tests that run the real `hmmlfm` binary.

use std::process::Command;

fn hmmlfm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_hmmlfm"))
}

#[test]
fn version_flag_prints_the_package_version() {
    let out = hmmlfm().arg("--version").output().expect("run hmmlfm");
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).expect("utf-8");
    assert_eq!(text.trim(), format!("hmmlfm {}", env!("CARGO_PKG_VERSION")));
}

#[test]
fn unknown_usage_exits_with_code_two() {
    let out = hmmlfm().arg("frobnicate").output().expect("run hmmlfm");
    assert_eq!(out.status.code(), Some(2));
}
