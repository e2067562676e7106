//! The workspace's layout, enforced: which crate may depend on which, what the server links,
//! and no cycle between the top-level modules of any crate (docs/explanation/architecture.md).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The crates, by folder under `env-server/`, with the workspace crates each may depend on.
const CRATES: [(&str, &str, &[&str]); 4] = [
    ("sim", "osteodrill-sim", &[]),
    ("lab", "osteodrill-lab", &["osteodrill-sim"]),
    ("server", "osteodrill-server", &["osteodrill-sim"]),
    (
        "cli",
        "osteodrill-cli",
        &["osteodrill-lab", "osteodrill-server", "osteodrill-sim"],
    ),
];

fn manifest(dir: &str) -> toml::Table {
    let path = workspace().join("env-server").join(dir).join("Cargo.toml");
    toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

#[test]
fn each_crate_depends_only_on_the_crates_below_it() {
    let members: Vec<String> = toml::from_str::<toml::Table>(
        &std::fs::read_to_string(workspace().join("Cargo.toml")).unwrap(),
    )
    .unwrap()["workspace"]["members"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_str().unwrap().to_string())
        .collect();
    let listed: Vec<String> = CRATES
        .iter()
        .map(|(dir, _, _)| format!("env-server/{dir}"))
        .collect();
    assert_eq!(members, listed, "a crate was added: give it its place here");
    for (dir, name, allowed) in CRATES {
        let m = manifest(dir);
        assert_eq!(m["package"]["name"].as_str(), Some(name));
        let all = m["dependencies"].as_table().unwrap();
        // Libraries return error enums; anyhow is the binary's.
        assert_eq!(
            all.contains_key("anyhow"),
            dir == "cli",
            "{name} and anyhow"
        );
        let deps: BTreeSet<&str> = all
            .keys()
            .map(String::as_str)
            .filter(|d| d.starts_with("osteodrill"))
            .collect();
        assert_eq!(
            deps,
            allowed.iter().copied().collect(),
            "{name} depends on workspace crates it should not"
        );
    }
}

/// Every crate `package` links (normal dependencies, transitively), by `cargo tree`.
fn linked(package: &str) -> BTreeSet<String> {
    let out = Command::new(env!("CARGO"))
        .current_dir(workspace())
        .args([
            "tree",
            "--locked",
            "--offline",
            "-e",
            "normal",
            "--prefix",
            "none",
        ])
        .args(["-p", package])
        .output()
        .expect("cargo tree");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(String::from))
        .collect()
}

#[test]
fn the_server_and_the_simulation_link_no_optimiser_plotting_or_command_line_library() {
    for package in ["osteodrill-server", "osteodrill-sim"] {
        let deps = linked(package);
        assert!(
            deps.contains("osteodrill-sim"),
            "cargo tree listed {deps:?}"
        );
        for lab_only in ["argmin", "plotters", "clap", "osteodrill-lab"] {
            assert!(!deps.contains(lab_only), "{package} links {lab_only}");
        }
    }
    let lab = linked("osteodrill-lab");
    assert!(lab.contains("argmin") && lab.contains("plotters"));
}

/// The top-level modules of `crate::…` paths a source file names outside comments.
fn named_modules(text: &str) -> BTreeSet<String> {
    let mut names = BTreeSet::new();
    for line in text.lines().filter(|l| !l.trim_start().starts_with("//")) {
        let mut rest = line;
        while let Some(i) = rest.find("crate::") {
            let after = &rest[i + "crate::".len()..];
            let name: String = after
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() {
                names.insert(name);
            }
            rest = after;
        }
        // `use crate::{a, b::c}`: each name in the braces.
        if let Some(i) = line.find("crate::{") {
            let inner = &line[i + "crate::{".len()..];
            for part in inner.split(['}', ',']) {
                let name: String = part
                    .trim()
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if !name.is_empty() && name != "self" {
                    names.insert(name);
                }
            }
        }
    }
    names
}

/// Module → the modules it names, for the top-level modules of `src` (a folder is one module).
fn module_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut files = vec![src.to_path_buf()];
    while let Some(p) = files.pop() {
        if p.is_dir() {
            files.extend(std::fs::read_dir(&p).unwrap().map(|e| e.unwrap().path()));
            continue;
        }
        if p.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let top = p.strip_prefix(src).unwrap().components().next().unwrap();
        let top = top.as_os_str().to_str().unwrap().trim_end_matches(".rs");
        if top == "lib" || top == "main" {
            continue;
        }
        let named = named_modules(&std::fs::read_to_string(&p).unwrap());
        let entry = graph.entry(top.to_string()).or_default();
        entry.extend(named.into_iter().filter(|n| n != top));
    }
    graph
}

/// A cycle in `graph`, as the modules along it, if there is one.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        graph: &BTreeMap<String, BTreeSet<String>>,
        node: &str,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = path.iter().position(|n| n == node) {
            let mut cycle = path[at..].to_vec();
            cycle.push(node.to_string());
            return Some(cycle);
        }
        if done.contains(node) {
            return None;
        }
        path.push(node.to_string());
        for next in graph.get(node).into_iter().flatten() {
            if let Some(c) = visit(graph, next, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(node.to_string());
        None
    }
    let mut done = BTreeSet::new();
    graph
        .keys()
        .find_map(|n| visit(graph, n, &mut Vec::new(), &mut done))
}

#[test]
fn no_crate_has_a_cycle_between_its_modules() {
    for (dir, name, _) in CRATES {
        let graph = module_graph(&workspace().join("env-server").join(dir).join("src"));
        if let Some(cycle) = find_cycle(&graph) {
            panic!(
                "{name}: the modules import each other: {}",
                cycle.join(" → ")
            );
        }
    }
}

#[test]
fn the_cycle_check_sees_a_cycle() {
    let graph: BTreeMap<String, BTreeSet<String>> = [
        (
            "sessions",
            named_modules("use crate::{error, plane::MemoryPlane};"),
        ),
        (
            "plane",
            named_modules("    let s = crate::sessions::get();"),
        ),
        ("error", BTreeSet::new()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    assert_eq!(
        find_cycle(&graph),
        Some(vec!["plane".into(), "sessions".into(), "plane".into()])
    );
    assert!(named_modules("// crate::sessions in a comment").is_empty());
    let mut acyclic = graph;
    acyclic.insert("plane".into(), BTreeSet::new());
    assert_eq!(find_cycle(&acyclic), None);
}
