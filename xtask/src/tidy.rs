//! `cargo xtask tidy`: the code map of `docs/ARCHITECTURE.md`, checked (run by
//! `cargo test` through `xtask/tests/tidy.rs`).
//!
//! - **Dependency edges** (from `cargo metadata`, normal dependencies only: a test may
//!   render with MuJoCo): no core crate depends on the simulator (`env-mujoco`,
//!   `mujoco-sys`) or on the terminal and plotting crates (`indicatif`, `plotters`), and
//!   the motor system reads messages, not the sensor module (`motor-system` does not
//!   depend on `sensor-module`), and the runner names no backend (`orchestrator` has
//!   `env-mujoco` only as the optional dependency of its `mujoco` feature, named in
//!   `src/backends.rs` alone, where callers get their backends).
//! - **Builds without MuJoCo**: `xtask` without its `mujoco` feature pulls in neither
//!   `env-mujoco` nor `mujoco-sys` (`cargo tree`).
//! - **`unsafe`** only in the MuJoCo crates: no other crate's sources use the keyword or
//!   allow `unsafe_code`.
//! - **Sizes** ([`sizes`]): no source file over 700 lines and no function over 80 lines
//!   outside tests.
//! - **The map is complete**: every workspace crate has its entry (`` **`name`** ``) in
//!   ARCHITECTURE.md, and every entry names a crate that exists.

mod sizes;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use serde_json::Value;

/// The crates that hold the system's logic and messages: none may depend on the
/// simulator or on terminal or plotting crates.
pub const CORE: [&str; 7] = [
    "cmp-messages",
    "stream",
    "environment",
    "sensor-module",
    "learning-module",
    "motor-system",
    "goal-state-generator",
];

/// What no core crate may depend on.
pub const FORBIDDEN_FOR_CORE: [&str; 4] = ["env-mujoco", "mujoco-sys", "indicatif", "plotters"];

/// Edges forbidden besides those of [`FORBIDDEN_FOR_CORE`]: (crate, dependency, why).
pub const FORBIDDEN_EDGES: [(&str, &str, &str); 1] = [(
    "motor-system",
    "sensor-module",
    "the motor policies read CMP messages (PatchReading) and the environment's on-object mask",
)];

/// Edges allowed only as an optional dependency (behind a feature) that one source file
/// alone names: (crate, dependency, that file under the crate's folder, why).
pub const OPTIONAL_EDGES: [(&str, &str, &str, &str); 1] = [(
    "orchestrator",
    "env-mujoco",
    "src/backends.rs",
    "the runner gets its environments from the backend its caller passes in \
     (RunPaths::backend); backends.rs is where callers get them, MuJoCo only with the \
     `mujoco` feature",
)];

/// The only crates whose sources may use `unsafe`.
pub const UNSAFE_ALLOWED: [&str; 2] = ["mujoco-sys", "env-mujoco"];

/// One workspace crate as `cargo metadata` describes it.
#[derive(Debug)]
struct Crate {
    name: String,
    dir: PathBuf,
    /// Names of its normal (not dev, not build) dependencies.
    normal_deps: BTreeSet<String>,
    /// Those of them that are optional (behind a feature).
    optional_deps: BTreeSet<String>,
}

/// Runs every check on the workspace at `root`; the error lists every violation.
pub fn run(root: &Path) -> Result<()> {
    let crates = workspace_crates(root)?;
    let architecture = root.join("docs/ARCHITECTURE.md");
    let map = std::fs::read_to_string(&architecture)
        .with_context(|| format!("reading {}", architecture.display()))?;
    let mut problems = Vec::new();
    problems.extend(edge_problems(&crates));
    problems.extend(optional_edge_problems(&crates)?);
    problems.extend(without_mujoco_problems(root)?);
    for c in &crates {
        if !UNSAFE_ALLOWED.contains(&c.name.as_str()) {
            problems.extend(unsafe_problems(&c.name, &c.dir.join("src"))?);
        }
    }
    problems.extend(map_problems(&crates, &map));
    let mut sources = Vec::new();
    for c in &crates {
        collect_rs(&c.dir.join("src"), &mut sources)?;
    }
    let (files, mut functions) = sizes::measure(&sources)?;
    problems.extend(sizes::problems(&files, &functions));
    if problems.is_empty() {
        println!(
            "tidy: {} crates; dependency edges, unsafe, ARCHITECTURE.md entries and sizes are as \
             the map says",
            crates.len()
        );
        functions.sort_by(|a, b| b.cmp(a));
        println!("tidy: the longest functions:");
        for f in functions.iter().take(10) {
            let file = f.file.strip_prefix(root).unwrap_or(&f.file);
            println!(
                "  {:>3} lines  {}:{} {}",
                f.lines,
                file.display(),
                f.line,
                f.name
            );
        }
        return Ok(());
    }
    for p in &problems {
        eprintln!("tidy: {p}");
    }
    bail!(
        "{} tidy problem(s); see docs/ARCHITECTURE.md",
        problems.len()
    )
}

/// The crates that link MuJoCo or GL.
pub const MUJOCO_CRATES: [&str; 2] = ["env-mujoco", "mujoco-sys"];

/// A build of xtask without its `mujoco` feature must pull in no MuJoCo crate (from
/// `cargo tree`, normal dependencies).
fn without_mujoco_problems(root: &Path) -> Result<Vec<String>> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let output = Command::new(cargo)
        .args([
            "tree",
            "-p",
            "xtask",
            "--no-default-features",
            "-e",
            "normal",
        ])
        .args(["--prefix", "none", "--offline"])
        .current_dir(root)
        .output()
        .context("running cargo tree")?;
    if !output.status.success() {
        bail!(
            "cargo tree failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    Ok(without_mujoco_problems_in(&String::from_utf8_lossy(
        &output.stdout,
    )))
}

fn without_mujoco_problems_in(tree: &str) -> Vec<String> {
    let mut found: Vec<&str> = (tree.lines())
        .filter_map(|line| line.split_whitespace().next())
        .filter(|name| MUJOCO_CRATES.contains(name))
        .collect();
    found.sort_unstable();
    found.dedup();
    (found.into_iter())
        .map(|name| {
            format!(
                "xtask without its `mujoco` feature depends on {name}: a build without MuJoCo \
                 must link no libmujoco or EGL (make the dependency optional behind `mujoco`)"
            )
        })
        .collect()
}

fn workspace_crates(root: &Path) -> Result<Vec<Crate>> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let output = Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(root)
        .output()
        .context("running cargo metadata")?;
    if !output.status.success() {
        bail!(
            "cargo metadata failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let metadata: Value =
        serde_json::from_slice(&output.stdout).context("parsing cargo metadata's output")?;
    let packages = metadata["packages"]
        .as_array()
        .context("cargo metadata lists no packages")?;
    packages
        .iter()
        .map(|p| {
            let name = p["name"].as_str().context("a package without a name")?;
            let manifest = p["manifest_path"]
                .as_str()
                .context("a package without a manifest path")?;
            let normal: Vec<&Value> = (p["dependencies"].as_array().into_iter().flatten())
                .filter(|d| d["kind"].is_null())
                .collect();
            let names = |optional_only: bool| {
                (normal.iter())
                    .filter(|d| !optional_only || d["optional"].as_bool() == Some(true))
                    .filter_map(|d| d["name"].as_str().map(str::to_owned))
                    .collect()
            };
            let (normal_deps, optional_deps) = (names(false), names(true));
            Ok(Crate {
                name: name.to_owned(),
                dir: Path::new(manifest)
                    .parent()
                    .context("a manifest path without a folder")?
                    .to_owned(),
                normal_deps,
                optional_deps,
            })
        })
        .collect()
}

fn edge_problems(crates: &[Crate]) -> Vec<String> {
    let mut problems = Vec::new();
    for c in crates.iter().filter(|c| CORE.contains(&c.name.as_str())) {
        for dep in FORBIDDEN_FOR_CORE {
            if c.normal_deps.contains(dep) {
                problems.push(format!(
                    "{} depends on {dep}: a core crate never depends on the simulator or on \
                     terminal or plotting crates",
                    c.name
                ));
            }
        }
    }
    for (from, to, why) in FORBIDDEN_EDGES {
        if crates
            .iter()
            .any(|c| c.name == from && c.normal_deps.contains(to))
        {
            problems.push(format!("{from} depends on {to}: {why}"));
        }
    }
    for (from, to, _, why) in OPTIONAL_EDGES {
        if (crates.iter())
            .any(|c| c.name == from && c.normal_deps.contains(to) && !c.optional_deps.contains(to))
        {
            problems.push(format!(
                "{from} depends on {to} other than as an optional dependency: {why}"
            ));
        }
    }
    problems
}

/// Source files of an [`OPTIONAL_EDGES`] crate, other than the one allowed, that name
/// the dependency (its Rust name, outside comments and strings).
fn optional_edge_problems(crates: &[Crate]) -> Result<Vec<String>> {
    let mut problems = Vec::new();
    for (from, to, allowed, why) in OPTIONAL_EDGES {
        let Some(c) = crates.iter().find(|c| c.name == from) else {
            continue;
        };
        let rust_name = to.replace('-', "_");
        let mut files = Vec::new();
        collect_rs(&c.dir.join("src"), &mut files)?;
        for file in files.iter().filter(|f| !f.ends_with(allowed)) {
            let text = std::fs::read_to_string(file)
                .with_context(|| format!("reading {}", file.display()))?;
            for (i, line) in text.lines().enumerate() {
                let code = strip_strings(line.split("//").next().unwrap_or(""));
                if (code.split(|c: char| !(c.is_alphanumeric() || c == '_')))
                    .any(|w| w == rust_name)
                {
                    problems.push(format!(
                        "{}:{}: {from} names {rust_name} outside {allowed}: {why}",
                        file.display(),
                        i + 1
                    ));
                }
            }
        }
    }
    Ok(problems)
}

/// The `unsafe` keyword (outside comments and string literals, roughly: the text before
/// a `//` on the line, without quoted parts) or an `allow(unsafe_code)` in `src`.
fn unsafe_problems(name: &str, src: &Path) -> Result<Vec<String>> {
    let mut problems = Vec::new();
    let mut files = Vec::new();
    collect_rs(src, &mut files)?;
    for file in files {
        let text = std::fs::read_to_string(&file)
            .with_context(|| format!("reading {}", file.display()))?;
        for (i, line) in text.lines().enumerate() {
            let code = strip_strings(line.split("//").next().unwrap_or(""));
            let has_keyword = code
                .split(|c: char| !(c.is_alphanumeric() || c == '_'))
                .any(|w| w == "unsafe");
            if has_keyword || code.contains("allow(unsafe_code)") {
                problems.push(format!(
                    "{}:{}: `unsafe` in {name}; only {} may use it",
                    file.display(),
                    i + 1,
                    UNSAFE_ALLOWED.join(" and ")
                ));
            }
        }
    }
    Ok(problems)
}

fn strip_strings(code: &str) -> String {
    let mut out = String::new();
    let mut in_string = false;
    let mut escaped = false;
    for c in code.chars() {
        match (in_string, c) {
            (true, '\\') if !escaped => escaped = true,
            (true, '"') if !escaped => in_string = false,
            (true, _) => escaped = false,
            (false, '"') => in_string = true,
            (false, c) => out.push(c),
        }
    }
    out
}

fn collect_rs(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    for entry in entries {
        let path = entry?.path();
        if path.is_dir() {
            collect_rs(&path, out)?;
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    out.sort();
    Ok(())
}

/// Crates without an ARCHITECTURE.md entry, and entries that name no crate.
fn map_problems(crates: &[Crate], map: &str) -> Vec<String> {
    let entries: BTreeSet<&str> = map
        .split("**`")
        .skip(1)
        .filter_map(|rest| rest.split_once("`**").map(|(name, _)| name))
        .collect();
    let names: BTreeSet<&str> = crates.iter().map(|c| c.name.as_str()).collect();
    let mut problems: Vec<String> = names
        .difference(&entries)
        .map(|n| format!("crate {n} has no entry (**`{n}`**) in docs/ARCHITECTURE.md"))
        .collect();
    problems.extend(
        entries
            .difference(&names)
            .map(|n| format!("docs/ARCHITECTURE.md has an entry for {n}, which is not a crate")),
    );
    problems
}

#[cfg(test)]
mod tests {
    use super::*;

    fn krate(name: &str, deps: &[&str]) -> Crate {
        Crate {
            name: name.into(),
            dir: PathBuf::from(name),
            normal_deps: deps.iter().map(|d| d.to_string()).collect(),
            optional_deps: BTreeSet::new(),
        }
    }

    #[test]
    fn a_core_crate_on_the_simulator_is_a_problem() {
        let crates = [
            krate("learning-module", &["cmp-messages", "env-mujoco"]),
            krate("orchestrator", &["env-mujoco"]),
            krate("motor-system", &["sensor-module"]),
            krate("xtask", &["env-mujoco", "orchestrator"]),
        ];
        let problems = edge_problems(&crates);
        assert_eq!(problems.len(), 3, "{problems:?}");
        assert!(problems[0].starts_with("learning-module depends on env-mujoco"));
        assert!(problems[1].starts_with("motor-system depends on sensor-module"));
        assert!(problems[2].starts_with("orchestrator depends on env-mujoco other than"));
        // As an optional dependency it may, but only backends.rs may name it.
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("src")).unwrap();
        std::fs::write(
            dir.path().join("src/backends.rs"),
            "fn m() { env_mujoco::MujocoBackend; }\n",
        )
        .unwrap();
        std::fs::write(
            dir.path().join("src/run.rs"),
            "// env_mujoco in a comment\nlet s = \"env_mujoco\";\n",
        )
        .unwrap();
        let mut orchestrator = krate("orchestrator", &["env-mujoco"]);
        orchestrator.dir = dir.path().to_owned();
        orchestrator.optional_deps.insert("env-mujoco".into());
        let crates = [orchestrator];
        assert!(edge_problems(&crates).is_empty());
        assert!(optional_edge_problems(&crates).unwrap().is_empty());
        std::fs::write(
            dir.path().join("src/run.rs"),
            "fn f() {\n    let b = env_mujoco::MujocoBackend;\n}\n",
        )
        .unwrap();
        let problems = optional_edge_problems(&crates).unwrap();
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(
            problems[0].contains("run.rs:2: orchestrator names env_mujoco"),
            "{problems:?}"
        );
    }

    #[test]
    fn a_mujoco_crate_in_the_featureless_tree_is_a_problem() {
        assert!(without_mujoco_problems_in("xtask v0.1.0\nenv-raycast v0.1.0\n").is_empty());
        let problems =
            without_mujoco_problems_in("xtask v0.1.0\nenv-mujoco v0.1.0\nmujoco-sys v0.1.0\n");
        assert_eq!(problems.len(), 2, "{problems:?}");
        assert!(
            problems[0].contains("depends on env-mujoco"),
            "{problems:?}"
        );
    }

    #[test]
    fn unsafe_is_found_in_code_not_in_comments_or_strings() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("a.rs"),
            "// unsafe in a comment\nlet s = \"unsafe\";\nfn f() { unsafe { g() } }\n",
        )
        .unwrap();
        let problems = unsafe_problems("x", dir.path()).unwrap();
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(problems[0].contains("a.rs:3"), "{problems:?}");
    }

    #[test]
    fn every_crate_needs_an_entry_and_every_entry_a_crate() {
        let crates = [krate("a", &[]), krate("b", &[])];
        let problems = map_problems(&crates, "- **`a`**: one\n- **`c`**: gone\n");
        assert_eq!(problems.len(), 2, "{problems:?}");
        assert!(problems[0].contains("crate b has no entry"));
        assert!(problems[1].contains("entry for c"));
    }
}
