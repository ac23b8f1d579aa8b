//! The layer table of ARCHITECTURE.md, enforced: every `crate::…` path in the library's
//! non-test code must point to a module of its own layer or of a layer above it (lower rank),
//! and every module must be placed by the table.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// (module path prefix → (rank, layer name)), from the table's rows.
fn table() -> BTreeMap<String, (u32, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("ARCHITECTURE.md")).unwrap();
    let mut out = BTreeMap::new();
    for line in text.lines() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        // "| rank | layer | modules | crates |" → ["", rank, layer, modules, crates, ""]
        if cells.len() < 5 {
            continue;
        }
        let Ok(rank) = cells[1].parse::<u32>() else {
            continue;
        };
        // Module names are the back-quoted words of the modules cell that look like paths.
        for (i, part) in cells[3].split('`').enumerate() {
            if i % 2 == 1
                && part
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c == '_' || c == ':')
            {
                let previous = out.insert(part.to_string(), (rank, cells[2].to_string()));
                assert!(
                    previous.is_none(),
                    "{part} is placed twice in ARCHITECTURE.md"
                );
            }
        }
    }
    assert!(out.len() > 20, "the layer table was not found: {out:?}");
    out
}

/// The table entry that places `path` (its longest listed prefix).
fn place<'a>(table: &'a BTreeMap<String, (u32, String)>, path: &str) -> Option<(&'a str, u32)> {
    let segments: Vec<&str> = path.split("::").collect();
    (1..=segments.len()).rev().find_map(|n| {
        let key = segments[..n].join("::");
        table.get_key_value(&key).map(|(k, v)| (k.as_str(), v.0))
    })
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The module path of a file under src/ (`src/live/dds.rs` → `live::dds`, `src/bag/mod.rs` → `bag`).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    parts.join("::")
}

/// The code of a file without comments and without its `#[cfg(test)]` modules.
fn code(text: &str) -> String {
    let mut out = String::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        let t = line.trim_start();
        if t.starts_with("#[cfg(test)]") {
            // Skip the attribute's item: to the line that closes its braces.
            let mut depth = 0i32;
            let mut opened = false;
            for l in lines.by_ref() {
                depth += l.matches('{').count() as i32 - l.matches('}').count() as i32;
                opened |= l.contains('{');
                if opened && depth <= 0 {
                    break;
                }
            }
            continue;
        }
        let line = line.split("//").next().unwrap_or("");
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// Every `crate::a::b::…` path in `code` (lower-case segments only: modules).
fn crate_paths(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let before = rest[..i].chars().last();
        rest = &rest[i + "crate::".len()..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue; // e.g. `metapose_crate::`
        }
        let mut segs = Vec::new();
        let mut tail = rest;
        loop {
            let n = tail
                .find(|c: char| !(c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'))
                .unwrap_or(tail.len());
            if n == 0 {
                break;
            }
            segs.push(&tail[..n]);
            if !tail[n..].starts_with("::") {
                break;
            }
            tail = &tail[n + 2..];
        }
        if !segs.is_empty() {
            out.push(segs.join("::"));
        }
    }
    out
}

/// Upward edges `(from, to, path)` of the library, and modules the table does not place.
fn violations() -> (Vec<String>, Vec<String>) {
    let table = table();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut upward = Vec::new();
    let mut unplaced = Vec::new();
    for f in files {
        let module = module_of(&src, &f);
        if module == "lib" || module == "main" || module.starts_with("cmd") {
            continue; // the crate root and the binary
        }
        let Some((from_entry, from_rank)) = place(&table, &module) else {
            unplaced.push(module);
            continue;
        };
        let text = std::fs::read_to_string(&f).unwrap();
        for path in crate_paths(&code(&text)) {
            match place(&table, &path) {
                Some((to_entry, to_rank)) if to_rank > from_rank => upward.push(format!(
                    "{module} ({from_entry}, rank {from_rank}) uses crate::{path} ({to_entry}, rank {to_rank})"
                )),
                Some(_) => {}
                None => unplaced.push(format!("{path} (used by {module})")),
            }
        }
    }
    upward.sort();
    upward.dedup();
    unplaced.sort();
    unplaced.dedup();
    (upward, unplaced)
}

#[test]
fn no_module_uses_a_layer_below_its_own() {
    let (upward, unplaced) = violations();
    assert!(
        unplaced.is_empty(),
        "modules that ARCHITECTURE.md's layer table does not place:\n{}",
        unplaced.join("\n")
    );
    assert!(
        upward.is_empty(),
        "edges that point down ARCHITECTURE.md's layer table:\n{}",
        upward.join("\n")
    );
}

#[test]
fn the_checker_sees_paths_and_skips_comments_and_tests() {
    let text = "use crate::pnp::{solve_ransac, PnpParams};\n\
                // use crate::node::Node;\n\
                /// [`crate::render`] renders it.\n\
                fn f() { let _ = crate::geometry::axis_angle; }\n\
                #[cfg(test)]\nmod tests {\n    use crate::pipeline::Pipeline;\n}\n\
                fn g() { crate::live::dds::x(); }\n";
    assert_eq!(
        crate_paths(&code(text)),
        vec!["pnp", "geometry::axis_angle", "live::dds::x"]
    );
    let t = table();
    assert_eq!(place(&t, "live::dds::x").map(|p| p.0), Some("live"));
    // The longest prefix places a module: `keypoints::network` is inference, not data.
    assert_eq!(
        place(&t, "keypoints::network::x").map(|p| p.0),
        Some("keypoints::network")
    );
    assert!(place(&t, "keypoints::card").unwrap().1 < place(&t, "keypoints::network").unwrap().1);
    assert_eq!(
        place(&t, "ros::msgs::sensor_msgs").map(|p| p.0),
        Some("ros")
    );
    assert!(place(&t, "pnp").unwrap().1 < place(&t, "pipeline").unwrap().1);
}
