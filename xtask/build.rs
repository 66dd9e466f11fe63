//! The commit this binary is built from, as `TBS_BUILD_COMMIT` (see
//! `report::commit_now`): a binary kept aside and run in a checkout that has moved on
//! reports the code that ran, not the checkout's.

use std::path::Path;

fn main() {
    let manifest = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".to_owned());
    let root = Path::new(&manifest).join("..");
    println!(
        "cargo:rustc-env=TBS_BUILD_COMMIT={}",
        provenance::commit(&root)
    );
    // Again when the commit or any source changes (a "-dirty" build tells edits apart
    // only by this); only paths that exist, since a missing one reruns every build.
    for part in [
        ".git/HEAD",
        ".git/index",
        ".git/refs/heads",
        ".git/packed-refs",
        "crates",
        "xtask/src",
        "Cargo.toml",
        "Cargo.lock",
    ] {
        let path = root.join(part);
        if path.exists() {
            println!("cargo:rerun-if-changed={}", path.display());
        }
    }
}
