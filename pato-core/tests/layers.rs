//! No import runs up: every module of `pato-core` imports only its own layer and those below it.
//! The layers, lowest first, are DESIGN's; a new top-level module must be given one here.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// Lowest first. Layer 0 holds the utilities every layer may use (no PATO concepts in them).
const LAYERS: &[&[&str]] = &[
    &["files", "bridge", "progress", "report", "seeds", "stored", "Error"],
    &["config"],
    &["data"],
    &["model"],
    &["train"],
    // The assistive policy is the models behind the gate: the layer that computes the signals.
    &["assist", "assistive_policy"],
    &["agent"],
    // Evaluation runs an agent in the simulator, as a session does.
    &["fleet", "evaluate"],
    &["study"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// The top-level modules named by `crate::` paths in `text`, test modules left out.
fn imports(text: &str) -> BTreeSet<String> {
    let code = text.split("#[cfg(test)]").next().unwrap_or("");
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // `use crate::{a, b::c, d::{e, f}}`: the first name of each item at the top level.
            let (mut depth, mut expecting, mut name) = (0, true, String::new());
            for c in group.chars() {
                if depth == 0 && expecting {
                    if c.is_alphanumeric() || c == '_' {
                        name.push(c);
                        continue;
                    }
                    if c.is_whitespace() && name.is_empty() {
                        continue;
                    }
                    if !name.is_empty() {
                        out.insert(std::mem::take(&mut name));
                    }
                    expecting = false;
                }
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => expecting = true,
                    _ => {}
                }
            }
            if !name.is_empty() {
                out.insert(name);
            }
        } else {
            let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            if !name.is_empty() {
                out.insert(name);
            }
        }
    }
    out
}

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn no_module_imports_a_layer_above_its_own() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = vec![];
    sources(&src, &mut files);
    let mut upward = vec![];
    for file in &files {
        let relative = file.strip_prefix(&src).unwrap();
        let top = relative.components().next().unwrap().as_os_str().to_string_lossy().trim_end_matches(".rs").to_string();
        if top == "lib" {
            continue;
        }
        let own = layer_of(&top).unwrap_or_else(|| panic!("module `{top}` ({}) has no layer: give it one in tests/layers.rs and DESIGN", relative.display()));
        for name in imports(&std::fs::read_to_string(file).unwrap()) {
            if let Some(theirs) = layer_of(&name)
                && theirs > own
            {
                upward.push(format!("{} (layer {own}, `{top}`) imports `crate::{name}` (layer {theirs})", relative.display()));
            }
        }
    }
    assert!(upward.is_empty(), "imports that run up:\n{}", upward.join("\n"));
}

#[test]
fn the_scanner_sees_plain_paths_and_groups_and_skips_tests() {
    let text = "use crate::config::X;\nuse crate::{agent, fleet::Session, study::{a, b}};\nlet y = crate::model::f();\n#[cfg(test)]\nmod tests { use crate::train::Z; }";
    let found: Vec<String> = imports(text).into_iter().collect();
    assert_eq!(found, ["agent", "config", "fleet", "model", "study"]);
    // An upward import is what the main test reports: `config` importing `study`.
    assert!(layer_of("study").unwrap() > layer_of("config").unwrap());
}
