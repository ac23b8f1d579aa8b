//! BOP PLY reading and writing: a hand-written ascii fixture, round trips, the object meshes of
//! `models/`, and every kind of bad file giving an error that names the file and the place.

use std::path::{Path, PathBuf};

use metapose::mesh::{Mesh, MeshError};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn tmp_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("metapose-mesh-it-{}-{test}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Parses bytes as if they were a file called `bad.ply`.
fn parse(bytes: &[u8]) -> Result<Mesh, MeshError> {
    Mesh::parse_ply(Path::new("bad.ply"), bytes).map(|(m, _)| m)
}

fn quad_header(format: &str, vertices: usize, faces: usize) -> String {
    format!(
        "ply\nformat {format} 1.0\nelement vertex {vertices}\nproperty float x\n\
         property float y\nproperty float z\nelement face {faces}\n\
         property list uchar int vertex_indices\nend_header\n"
    )
}

fn binary_triangle(index: i32) -> Vec<u8> {
    let mut b = quad_header("binary_little_endian", 3, 1).into_bytes();
    for p in [[0f32, 0., 0.], [1., 0., 0.], [0., 1., 0.]] {
        for c in p {
            b.extend_from_slice(&c.to_le_bytes());
        }
    }
    b.push(3);
    for i in [0, 1, index] {
        b.extend_from_slice(&i.to_le_bytes());
    }
    b
}

#[test]
fn ascii_fixture_parses_with_polygons_colours_uvs_and_extra_elements() {
    let (m, tex) = Mesh::parse_ply(
        &fixture("quad_ascii.ply"),
        &std::fs::read(fixture("quad_ascii.ply")).unwrap(),
    )
    .unwrap();
    assert_eq!(tex.as_deref(), Some("none_here.png"));
    assert_eq!(m.positions_mm.len(), 5);
    assert_eq!(m.positions_mm[2], [100.0, 50.0, 0.0]);
    // The quad is fanned from its first vertex, then the triangle.
    assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 4]]);
    assert_eq!(m.colors[1], [0, 255, 0]);
    assert_eq!(m.colors[3], [10, 20, 30]);
    assert_eq!(m.uvs.as_ref().unwrap()[4], [0.5, 0.5]);
    // No normals in the file: computed, unit length, area-weighted (vertex 3 lies only on the
    // z = 0 quad, so its normal is ±z).
    let n3 = m.normals[3];
    assert!(n3[0].abs() < 1e-6 && n3[1].abs() < 1e-6 && (n3[2].abs() - 1.0).abs() < 1e-6);
    for n in &m.normals {
        assert!(((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt() - 1.0).abs() < 1e-5);
    }
    let bb = m.bounding_box_mm();
    assert_eq!(bb.size_mm(), nalgebra::Vector3::new(100.0, 50.0, 40.0));
}

#[test]
fn load_ply_of_a_textured_model_without_its_texture_names_the_texture() {
    let e = Mesh::load_ply(&fixture("quad_ascii.ply")).unwrap_err();
    match &e {
        MeshError::Texture { path, texture, .. } => {
            assert!(path.ends_with("quad_ascii.ply"));
            assert!(texture.ends_with("none_here.png"));
        }
        other => panic!("wrong error {other}"),
    }
    assert!(e.to_string().contains("none_here.png"), "{e}");
}

#[test]
fn binary_round_trip_preserves_everything_and_reads_as_ascii_too() {
    let dir = tmp_dir("round_trip");
    let mut m = Mesh::uv_sphere_mm(33.0, 12, 7);
    m.colors = (0..m.positions_mm.len())
        .map(|i| [(i * 7 % 256) as u8, (i * 13 % 256) as u8, (i % 256) as u8])
        .collect();
    m.texture = Some(image::RgbImage::from_fn(16, 8, |x, y| {
        image::Rgb([x as u8 * 10, y as u8 * 20, 99])
    }));
    let path = dir.join("obj_000042.ply");
    m.write_ply(&path).unwrap();
    assert!(dir.join("obj_000042.png").exists());
    let back = Mesh::load_ply(&path).unwrap();
    assert_eq!(back, m);
    assert!((back.diameter_mm() - 66.0).abs() < 1e-3);

    // The same mesh written as ascii by hand reads back identically (normals included).
    let mut s = String::from("ply\nformat ascii 1.0\nelement vertex ");
    s += &format!("{}\n", m.positions_mm.len());
    for p in ["x", "y", "z", "nx", "ny", "nz"] {
        s += &format!("property float {p}\n");
    }
    s += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
    s += "property float texture_u\nproperty float texture_v\n";
    s += &format!(
        "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        m.triangles.len()
    );
    let uvs = m.uvs.as_ref().unwrap();
    for (((p, n), c), t) in m
        .positions_mm
        .iter()
        .zip(&m.normals)
        .zip(&m.colors)
        .zip(uvs)
    {
        s += &format!(
            "{:?} {:?} {:?} {:?} {:?} {:?} {} {} {} {:?} {:?}\n",
            p[0], p[1], p[2], n[0], n[1], n[2], c[0], c[1], c[2], t[0], t[1]
        );
    }
    for t in &m.triangles {
        s += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    let (ascii, _) = Mesh::parse_ply(Path::new("ascii.ply"), s.as_bytes()).unwrap();
    assert_eq!(ascii.positions_mm, m.positions_mm);
    assert_eq!(ascii.normals, m.normals);
    assert_eq!(ascii.triangles, m.triangles);
    assert_eq!(ascii.uvs, m.uvs);
}

#[test]
fn big_endian_uint_indices_ushort_counts_and_double_coordinates() {
    let mut b = "ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty double x\n\
                 property double y\nproperty double z\nproperty float red\n\
                 property float green\nproperty float blue\nelement face 1\n\
                 property list ushort uint vertex_indices\nend_header\n"
        .as_bytes()
        .to_vec();
    for p in [[0f64, 0., 0.], [2., 0., 0.], [0., 3., 0.]] {
        for c in p {
            b.extend_from_slice(&c.to_be_bytes());
        }
        for c in [1.0f32, 0.5, 0.0] {
            b.extend_from_slice(&c.to_be_bytes());
        }
    }
    b.extend_from_slice(&3u16.to_be_bytes());
    for i in [2u32, 1, 0] {
        b.extend_from_slice(&i.to_be_bytes());
    }
    let m = parse(&b).unwrap();
    assert_eq!(m.positions_mm[2], [0.0, 3.0, 0.0]);
    assert_eq!(m.triangles, vec![[2, 1, 0]]);
    assert_eq!(m.colors[0], [255, 128, 0]);
}

#[test]
fn meshlab_face_texcoords_become_per_vertex_uvs() {
    let s = "ply\nformat ascii 1.0\ncomment TextureFile t.png\nelement vertex 4\n\
             property float x\nproperty float y\nproperty float z\nelement face 2\n\
             property list uchar int vertex_indices\nproperty list uchar float texcoord\n\
             end_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n\
             3 0 1 2 6 0 0 1 0 1 1\n3 0 2 3 6 0.5 0.5 1 1 0 1\n";
    let (m, tex) = Mesh::parse_ply(Path::new("t.ply"), s.as_bytes()).unwrap();
    assert_eq!(tex.as_deref(), Some("t.png"));
    // Vertex 0 is seen with two different uvs, vertex 2 with one: 5 vertices.
    assert_eq!(m.positions_mm.len(), 5);
    let uvs = m.uvs.unwrap();
    for (t, want) in m.triangles.iter().zip([
        [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
        [[0.5, 0.5], [1.0, 1.0], [0.0, 1.0]],
    ]) {
        for j in 0..3 {
            assert_eq!(uvs[t[j] as usize], want[j]);
        }
    }
}

#[test]
fn object_meshes_in_models_load_and_match_models_info() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let Ok(info) = std::fs::read_to_string(dir.join("models_info.json")) else {
        eprintln!("no models/models_info.json; nothing to compare");
        return;
    };
    let info: serde_json::Value = serde_json::from_str(&info).unwrap();
    let objs = info.as_object().unwrap();
    assert!(!objs.is_empty());
    for (id, entry) in objs {
        let path = dir.join(format!("obj_{:06}.ply", id.parse::<u32>().unwrap()));
        let m = Mesh::load_ply(&path).unwrap_or_else(|e| panic!("{e}"));
        assert!(m.triangles.len() >= 100, "{}", path.display());
        let d = entry["diameter"].as_f64().unwrap();
        assert!(
            (m.diameter_mm() - d).abs() < 1e-3 * d.max(1.0),
            "{}: diameter {} vs models_info {d}",
            path.display(),
            m.diameter_mm()
        );
        let bb = m.bounding_box_mm();
        let size = bb.size_mm();
        for (k, v) in [("size_x", size.x), ("size_y", size.y), ("size_z", size.z)] {
            let want = entry[k].as_f64().unwrap();
            assert!(
                (v - want).abs() < 1e-3,
                "{}: {k} {v} vs {want}",
                path.display()
            );
        }
    }
}

#[test]
fn missing_file_names_the_file() {
    let e = Mesh::load_ply(Path::new("/nonexistent/obj_000001.ply")).unwrap_err();
    assert!(matches!(e, MeshError::Io { .. }), "{e}");
    assert!(e.to_string().contains("/nonexistent/obj_000001.ply"), "{e}");
}

#[test]
fn wrong_headers_are_header_errors_with_line_numbers() {
    for (bytes, line, needle) in [
        (&b""[..], 1, "empty"),
        (b"PK\x03\x04 zip file\n", 1, "expected `ply`"),
        (
            b"ply\nformat binary_middle_endian 1.0\nend_header\n",
            2,
            "unknown format",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex many\nend_header\n",
            3,
            "count",
        ),
        (
            b"ply\nformat ascii 1.0\nproperty float x\nend_header\n",
            3,
            "before any element",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\nend_header\n",
            4,
            "half",
        ),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n",
            5,
            "end_header",
        ),
        (b"ply\nelement vertex 0\nend_header\n", 2, "format"),
    ] {
        match parse(bytes) {
            Err(MeshError::Header {
                line: l,
                message,
                path,
            }) => {
                assert_eq!(l, line, "{message}");
                assert!(message.contains(needle), "{message:?} lacks {needle:?}");
                assert_eq!(path, Path::new("bad.ply"));
            }
            other => panic!(
                "{:?}: expected a header error, got {other:?}",
                String::from_utf8_lossy(bytes)
            ),
        }
    }
}

#[test]
fn missing_elements_and_properties_are_named() {
    let e = parse(b"ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
        .unwrap_err();
    assert!(
        matches!(&e, MeshError::MissingElement { element, .. } if element == "vertex"),
        "{e}"
    );
    let e = parse(b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nend_header\n")
        .unwrap_err();
    assert!(
        matches!(&e, MeshError::MissingProperty { element, property, .. } if element == "vertex" && property == "z"),
        "{e}"
    );
    let e = parse(
        b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n\
          property float z\nelement face 0\nproperty list uchar int indices\nend_header\n",
    )
    .unwrap_err();
    assert!(
        matches!(&e, MeshError::MissingProperty { element, property, .. } if element == "face" && property == "vertex_indices"),
        "{e}"
    );
}

#[test]
fn truncated_binary_names_element_row_and_property() {
    let full = binary_triangle(2);
    assert!(parse(&full).is_ok());
    // Cut inside the face's indices, then inside the second vertex's y.
    let e = parse(&full[..full.len() - 2]).unwrap_err();
    assert!(
        matches!(&e, MeshError::Truncated { element, row: 0, property, .. } if element == "face" && property == "vertex_indices"),
        "{e}"
    );
    let header_len = full.len() - 3 * 12 - 13;
    let e = parse(&full[..header_len + 12 + 6]).unwrap_err();
    assert!(
        matches!(&e, MeshError::Truncated { element, row: 1, property, .. } if element == "vertex" && property == "y"),
        "{e}"
    );
    assert!(e.to_string().contains("bad.ply"), "{e}");
    // A header promising a billion vertices over a few bytes is an error, not an allocation.
    let mut huge = quad_header("binary_little_endian", 1_000_000_000, 0).into_bytes();
    huge.extend_from_slice(&[0; 24]);
    assert!(matches!(
        parse(&huge),
        Err(MeshError::Truncated { row: 2, .. })
    ));
}

#[test]
fn bad_indices_and_values_are_errors() {
    let e = parse(&binary_triangle(3)).unwrap_err();
    assert!(
        matches!(
            e,
            MeshError::IndexOutOfRange {
                face: 0,
                index: 3,
                vertex_count: 3,
                ..
            }
        ),
        "{e}"
    );
    let e = parse(&binary_triangle(-1)).unwrap_err();
    assert!(
        matches!(e, MeshError::IndexOutOfRange { index: -1, .. }),
        "{e}"
    );
    let mut s = quad_header("ascii", 3, 1);
    s += "0 0 0\n1 0 nan\n0 1 0\n3 0 1 2\n";
    let e = parse(s.as_bytes()).unwrap_err();
    assert!(
        matches!(&e, MeshError::InvalidValue { row: 1, property, .. } if property == "z"),
        "{e}"
    );
    let mut s = quad_header("ascii", 3, 1);
    s += "0 0 0\n1 0 zero\n0 1 0\n3 0 1 2\n";
    let e = parse(s.as_bytes()).unwrap_err();
    assert!(
        matches!(&e, MeshError::Parse { row: 1, property, token, .. } if property == "z" && token == "zero"),
        "{e}"
    );
    let mut s = quad_header("ascii", 3, 1);
    s += "0 0 0\n1 0 0\n0 1 0\n2 0 1\n";
    let e = parse(s.as_bytes()).unwrap_err();
    assert!(matches!(e, MeshError::BadFace { face: 0, .. }), "{e}");
    let mut s = quad_header("ascii", 3, 1);
    s += "0 0 0\n1 0 0\n0 1 0\n3 0 1\n";
    let e = parse(s.as_bytes()).unwrap_err();
    assert!(matches!(e, MeshError::Truncated { row: 0, .. }), "{e}");
}

#[test]
fn corrupt_texture_is_a_texture_error() {
    let dir = tmp_dir("corrupt_texture");
    let mut m = Mesh::rectangle_mm(10.0, 10.0, 1);
    m.texture = Some(image::RgbImage::new(2, 2));
    let path = dir.join("obj_000001.ply");
    m.write_ply(&path).unwrap();
    std::fs::write(dir.join("obj_000001.png"), b"not a png").unwrap();
    let e = Mesh::load_ply(&path).unwrap_err();
    assert!(matches!(e, MeshError::Texture { .. }), "{e}");
}
