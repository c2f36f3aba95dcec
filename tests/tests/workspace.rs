//! The workspace's own rules, checked from `cargo metadata` and the sources: the learners see
//! environments only through `hardline-envs`, and no crate declares a dependency it does not
//! use (rustc's `unused_crate_dependencies` misfires on test and bench targets, which see
//! the whole dependency list of their package).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde_json::Value;

fn metadata() -> Value {
    let out = std::process::Command::new(env!("CARGO"))
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON")
}

fn package<'a>(m: &'a Value, name: &str) -> &'a Value {
    m["packages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == name)
        .unwrap_or_else(|| panic!("no package {name}"))
}

/// (dependency name, kind: null | "dev" | "build") of a package.
fn deps(p: &Value) -> Vec<(String, Option<String>)> {
    p["dependencies"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| {
            (
                d["name"].as_str().unwrap().to_string(),
                d["kind"].as_str().map(str::to_string),
            )
        })
        .collect()
}

#[test]
fn the_learners_depend_on_no_workspace_crate_but_the_environments() {
    let m = metadata();
    let workspace: BTreeSet<String> = m["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect();
    let inner: BTreeSet<String> = deps(package(&m, "hardline-algos"))
        .into_iter()
        .map(|(n, _)| n)
        .filter(|n| workspace.contains(n))
        .collect();
    assert_eq!(
        inner,
        BTreeSet::from(["hardline-envs".to_string()]),
        "hardline-algos must see environments only through hardline-envs' traits"
    );
    let all: BTreeSet<String> = deps(package(&m, "hardline-algos"))
        .into_iter()
        .map(|(n, _)| n)
        .collect();
    for net in ["tonic", "tokio", "prost", "hyper", "axum", "bytes"] {
        assert!(!all.contains(net), "hardline-algos depends on {net}");
    }
    // The environments know nothing of networking or learning; the client nothing of the server.
    let envs: BTreeSet<String> = deps(package(&m, "hardline-envs"))
        .into_iter()
        .filter(|(_, k)| k.is_none())
        .map(|(n, _)| n)
        .collect();
    assert!(envs.iter().all(|n| !workspace.contains(n)), "{envs:?}");
    assert!(!deps(package(&m, "hardline-client"))
        .iter()
        .any(|(n, _)| n == "hardline-server"));
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|x| x == "rs") {
            out.push(path);
        }
    }
}

/// Dependencies a crate uses without naming them in its sources, with the reason.
const USED_UNNAMED: &[(&str, &str, &str)] = &[
    (
        "hardline-proto",
        "prost",
        "the generated code in OUT_DIR names it",
    ),
    (
        "hardline-proto",
        "tonic-prost",
        "the generated code in OUT_DIR names it",
    ),
];

#[test]
fn every_declared_dependency_is_used() {
    let m = metadata();
    let mut unused = vec![];
    for p in m["packages"].as_array().unwrap() {
        let name = p["name"].as_str().unwrap();
        let root = Path::new(p["manifest_path"].as_str().unwrap())
            .parent()
            .unwrap()
            .to_path_buf();
        let mut files = vec![];
        let mut build = vec![];
        for d in ["src", "tests", "benches", "examples"] {
            rust_files(&root.join(d), &mut files);
        }
        if root.join("build.rs").exists() {
            build.push(root.join("build.rs"));
        }
        let read = |fs: &[PathBuf]| {
            fs.iter()
                .map(|f| std::fs::read_to_string(f).unwrap())
                .collect::<Vec<_>>()
                .join("\n")
        };
        let (code, build_code) = (read(&files), read(&build));
        for (dep, kind) in deps(p) {
            if USED_UNNAMED.iter().any(|(c, d, _)| *c == name && *d == dep) {
                continue;
            }
            let ident = dep.replace('-', "_");
            let haystack = if kind.as_deref() == Some("build") {
                &build_code
            } else {
                &code
            };
            let named = [
                format!("{ident}::"),
                format!("use {ident}"),
                format!("{ident} as"),
            ]
            .iter()
            .any(|needle| haystack.contains(needle.as_str()));
            if !named {
                unused.push(format!(
                    "{name} → {dep} ({})",
                    kind.unwrap_or("normal".into())
                ));
            }
        }
    }
    assert!(unused.is_empty(), "declared but never named: {unused:#?}");
}
