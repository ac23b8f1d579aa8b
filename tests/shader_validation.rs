//! Every WGSL shader under `src/` parses and validates with naga (no GPU needed), so a shader
//! error shows up in CI on any machine rather than at pipeline creation on a GPU.

use std::path::{Path, PathBuf};

fn wgsl_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("read src dir") {
        let path = entry.expect("dir entry").path();
        if path.is_dir() {
            wgsl_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "wgsl") {
            out.push(path);
        }
    }
}

#[test]
fn every_wgsl_shader_validates_with_naga() {
    let mut files = Vec::new();
    wgsl_files(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        &mut files,
    );
    assert!(!files.is_empty(), "no .wgsl files found under src/");
    for path in files {
        let src = std::fs::read_to_string(&path).expect("read shader");
        let module = naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| {
            panic!("{}: {}", path.display(), e.emit_to_string(&src));
        });
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&src)));
    }
}

#[test]
fn shader_has_the_entry_points_the_renderer_uses() {
    let src = include_str!("../src/render/shader.wgsl");
    let module = naga::front::wgsl::parse_str(src).expect("parse");
    let names: Vec<&str> = module
        .entry_points
        .iter()
        .map(|e| e.name.as_str())
        .collect();
    for want in ["vs_main", "fs_main", "fs_depth"] {
        assert!(
            names.contains(&want),
            "missing entry point {want}: {names:?}"
        );
    }
}
