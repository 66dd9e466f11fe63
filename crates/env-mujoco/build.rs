//! Compiles the small C error guard (csrc/guard.c) that turns MuJoCo errors into codes.
fn main() {
    println!("cargo:rerun-if-changed=csrc/guard.c");
    cc::Build::new()
        .file("csrc/guard.c")
        .include("/usr/include")
        .warnings(true)
        .compile("tbs_mujoco_guard");
    println!("cargo:rustc-link-lib=dylib=mujoco");
}
