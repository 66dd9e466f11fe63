//! The serial path stays buildable: `learning-module` without its default `parallel`
//! feature (rayon) type-checks, every target of it (library, tests, benches, examples;
//! not `benches/neighbour_query.rs`, which needs the `bench-internals` feature).
//! Checked in its own target dir, `target/no-default-features`, so that the inner cargo
//! never waits for the build-directory lock the outer `cargo test` holds. A warm run,
//! nothing changed, takes under a second; the first fills about 230 MB and takes minutes
//! (2-5 on two cores), which would make CI's fresh-clone run over a third longer, so the
//! suite skips it: run it with
//! `cargo test -p xtask --test no_default_features -- --ignored`.

use std::path::Path;
use std::process::Command;

#[test]
#[ignore = "minutes on a cold target dir; run with -- --ignored"]
fn learning_module_checks_without_default_features() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let output = Command::new(env!("CARGO"))
        .args(["check", "--offline", "-p", "learning-module"])
        .args(["--no-default-features", "--all-targets"])
        .arg("--target-dir")
        .arg(root.join("target/no-default-features"))
        .current_dir(root)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "cargo check -p learning-module --no-default-features --all-targets failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
}
