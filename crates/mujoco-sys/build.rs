//! Generates the MuJoCo 2.2 bindings from Debian's header and links `libmujoco`.
//!
//! Fails with a message naming the Debian package when the header, the library or
//! libclang is missing.

use std::path::{Path, PathBuf};

const HEADER_DIR: &str = "/usr/include/mujoco";
const LIB_DIRS: &[&str] = &[
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib",
];

fn main() {
    println!("cargo:rerun-if-changed=wrapper.h");
    println!("cargo:rerun-if-env-changed=MUJOCO_INCLUDE_DIR");
    println!("cargo:rerun-if-env-changed=MUJOCO_LIB_DIR");

    let include_dir = std::env::var("MUJOCO_INCLUDE_DIR").unwrap_or_else(|_| HEADER_DIR.into());
    let header = Path::new(&include_dir).join("mujoco.h");
    if !header.is_file() {
        fail(&format!(
            "MuJoCo header {} not found: install the Debian package `libmujoco-dev` \
             (apt-get install libmujoco-dev), or set MUJOCO_INCLUDE_DIR",
            header.display()
        ));
    }
    let lib_dir = match std::env::var("MUJOCO_LIB_DIR") {
        Ok(dir) => PathBuf::from(dir),
        Err(_) => LIB_DIRS
            .iter()
            .map(PathBuf::from)
            .find(|d| d.join("libmujoco.so").exists())
            .unwrap_or_else(|| {
                fail(
                    "libmujoco.so not found in the multiarch library directories: install the \
                     Debian package `libmujoco-dev` (apt-get install libmujoco-dev), or set \
                     MUJOCO_LIB_DIR",
                )
            }),
    };
    println!("cargo:rustc-link-search=native={}", lib_dir.display());
    println!("cargo:rustc-link-lib=dylib=mujoco");

    let parent = Path::new(&include_dir)
        .parent()
        .unwrap_or(Path::new("/usr/include"));
    let bindings = std::panic::catch_unwind(|| {
        bindgen::Builder::default()
            .header("wrapper.h")
            .clang_arg(format!("-I{}", parent.display()))
            .allowlist_function("mj_.*")
            .allowlist_function("mju_.*")
            .allowlist_function("mjv_.*")
            .allowlist_function("mjr_.*")
            .allowlist_type("mj.*")
            .allowlist_var("mj.*")
            .allowlist_var("mju_user_.*")
            .default_enum_style(bindgen::EnumVariation::Rust {
                non_exhaustive: false,
            })
            .derive_default(true)
            .layout_tests(true)
            .parse_callbacks(Box::new(bindgen::CargoCallbacks::new()))
            .generate()
    });
    let bindings = match bindings {
        Ok(Ok(b)) => b,
        Ok(Err(e)) => fail(&format!("bindgen failed on {}: {e}", header.display())),
        Err(_) => fail(
            "bindgen could not run libclang: install the Debian package `libclang-dev` \
             (apt-get install libclang-dev)",
        ),
    };
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    bindings
        .write_to_file(out.join("bindings.rs"))
        .unwrap_or_else(|e| fail(&format!("cannot write bindings: {e}")));
}

fn fail(message: &str) -> ! {
    eprintln!("error: {message}");
    println!("cargo:warning={message}");
    std::process::exit(1);
}
