//! Triangle meshes in millimetres, read from and written to BOP PLY files.
//!
//! BOP ships object models as PLY (`models/obj_XXXXXX.ply`, mm): binary little-endian or ascii,
//! vertex properties `x y z [nx ny nz] [red green blue [alpha]] [texture_u texture_v]` and faces
//! as a `vertex_indices` list. Textured models name their texture in a header comment,
//! `comment TextureFile obj_000001.png`, stored beside the PLY. This module reads all of that
//! (plus binary big-endian, any scalar type for any property, polygons fan-triangulated, and the
//! Meshlab variant with per-face `texcoord` lists) without panicking on bad input: every error
//! names the file and the element or property at fault.
//!
//! Texture coordinates follow the PLY / OpenGL convention: (0, 0) is the **bottom-left** corner
//! of the texture image, v grows upwards (so the image row is `(1 − v) · height`).
//!
//! This module has no GPU dependency; [`crate::render`] uploads a [`Mesh`] to the GPU. The mesh
//! and its geometry are here, the primitives (box, plane, sphere) in `primitives`, PLY reading
//! and writing in `ply`.

mod ply;
mod primitives;

use std::fmt;
use std::path::PathBuf;

use nalgebra::Vector3;

/// Why a PLY file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The file could not be opened or read (missing file, permissions).
    #[error("cannot read PLY {path}: {source}")]
    Io {
        /// The PLY file.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The file could not be written.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file being written (PLY or its texture).
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// The header is not a PLY header this reader understands.
    #[error("{path}: bad PLY header at line {line}: {message}")]
    Header {
        /// The PLY file.
        path: PathBuf,
        /// 1-based header line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A required element (`vertex`, `face`) is not declared.
    #[error("{path}: PLY has no `{element}` element")]
    MissingElement {
        /// The PLY file.
        path: PathBuf,
        /// The element name.
        element: String,
    },
    /// A required property is not declared, or has the wrong kind (list vs scalar).
    #[error("{path}: element `{element}` has no usable property `{property}`")]
    MissingProperty {
        /// The PLY file.
        path: PathBuf,
        /// The element name.
        element: String,
        /// The property name (or alternatives, `a|b`).
        property: String,
    },
    /// The data ends before the header's element counts are satisfied.
    #[error("{path}: data truncated in element `{element}` row {row}, property `{property}`")]
    Truncated {
        /// The PLY file.
        path: PathBuf,
        /// The element name.
        element: String,
        /// 0-based row of that element.
        row: usize,
        /// The property being read.
        property: String,
    },
    /// An ascii value does not parse as the declared type.
    #[error(
        "{path}: element `{element}` row {row}, property `{property}`: cannot parse {token:?}"
    )]
    Parse {
        /// The PLY file.
        path: PathBuf,
        /// The element name.
        element: String,
        /// 0-based row of that element.
        row: usize,
        /// The property being read.
        property: String,
        /// The offending text.
        token: String,
    },
    /// A value is NaN or infinite, or a list length is negative.
    #[error("{path}: element `{element}` row {row}, property `{property}`: invalid value {value}")]
    InvalidValue {
        /// The PLY file.
        path: PathBuf,
        /// The element name.
        element: String,
        /// 0-based row of that element.
        row: usize,
        /// The property.
        property: String,
        /// The value read.
        value: f64,
    },
    /// A face references a vertex that does not exist.
    #[error(
        "{path}: face {face} references vertex {index}, but there are only {vertex_count} vertices"
    )]
    IndexOutOfRange {
        /// The PLY file.
        path: PathBuf,
        /// 0-based face row.
        face: usize,
        /// The offending index.
        index: i64,
        /// Number of vertices in the file.
        vertex_count: usize,
    },
    /// A face has fewer than 3 vertices, or a `texcoord` list does not match its face.
    #[error("{path}: face {face}: {message}")]
    BadFace {
        /// The PLY file.
        path: PathBuf,
        /// 0-based face row.
        face: usize,
        /// What is wrong.
        message: String,
    },
    /// The texture named by `comment TextureFile` could not be loaded.
    #[error("{path}: cannot load texture {texture}: {source}")]
    Texture {
        /// The PLY file.
        path: PathBuf,
        /// The texture file.
        texture: PathBuf,
        /// The decoder's error.
        source: image::ImageError,
    },
    /// A mesh to be written is inconsistent (array lengths, indices).
    #[error("invalid mesh: {message}")]
    InvalidMesh {
        /// What is wrong.
        message: String,
    },
}

/// A triangle mesh, model frame, millimetres.
///
/// Every per-vertex array has `positions_mm.len()` entries. Triangles index into them.
#[derive(Clone, PartialEq)]
pub struct Mesh {
    /// Vertex positions in the model frame, mm.
    pub positions_mm: Vec<[f32; 3]>,
    /// Unit vertex normals, model frame (computed area-weighted when the file has none).
    pub normals: Vec<[f32; 3]>,
    /// Vertex colours, sRGB bytes (white when the file has none).
    pub colors: Vec<[u8; 3]>,
    /// Texture coordinates per vertex, (0, 0) = bottom-left of the texture, v up.
    pub uvs: Option<Vec<[f32; 2]>>,
    /// The texture image (row 0 at the top, as stored in the PNG).
    pub texture: Option<image::RgbImage>,
    /// Triangles as vertex indices (winding not relied upon; renderers cull nothing).
    pub triangles: Vec<[u32; 3]>,
}

impl fmt::Debug for Mesh {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Mesh")
            .field("vertices", &self.positions_mm.len())
            .field("triangles", &self.triangles.len())
            .field("uvs", &self.uvs.is_some())
            .field(
                "texture",
                &self.texture.as_ref().map(|t| (t.width(), t.height())),
            )
            .finish()
    }
}

/// Axis-aligned bounding box, model frame, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundingBox {
    /// Minimum corner, mm.
    pub min_mm: Vector3<f64>,
    /// Maximum corner, mm.
    pub max_mm: Vector3<f64>,
}

impl BoundingBox {
    /// Extent along x, y, z, mm (BOP `size_x`, `size_y`, `size_z`).
    pub fn size_mm(&self) -> Vector3<f64> {
        self.max_mm - self.min_mm
    }

    /// The 8 corners, mm.
    pub fn corners_mm(&self) -> [Vector3<f64>; 8] {
        let (a, b) = (self.min_mm, self.max_mm);
        std::array::from_fn(|i| {
            Vector3::new(
                if i & 1 == 0 { a.x } else { b.x },
                if i & 2 == 0 { a.y } else { b.y },
                if i & 4 == 0 { a.z } else { b.z },
            )
        })
    }
}

impl Mesh {
    /// A mesh from positions and triangles: white, untextured, area-weighted normals.
    ///
    /// # Errors
    /// [`MeshError::InvalidMesh`] when a triangle indexes past the vertices.
    pub fn from_triangles(
        positions_mm: Vec<[f32; 3]>,
        triangles: Vec<[u32; 3]>,
    ) -> Result<Self, MeshError> {
        let n = positions_mm.len();
        let mut mesh = Mesh {
            normals: Vec::new(),
            colors: vec![[255; 3]; n],
            uvs: None,
            texture: None,
            positions_mm,
            triangles,
        };
        mesh.validate()?;
        mesh.normals = compute_normals(&mesh.positions_mm, &mesh.triangles);
        Ok(mesh)
    }

    /// Checks that every per-vertex array has one entry per vertex and every index is in range.
    ///
    /// # Errors
    /// [`MeshError::InvalidMesh`] naming the inconsistency.
    pub fn validate(&self) -> Result<(), MeshError> {
        let n = self.positions_mm.len();
        let bad = |message: String| Err(MeshError::InvalidMesh { message });
        if !self.normals.is_empty() && self.normals.len() != n {
            return bad(format!("{} normals for {n} vertices", self.normals.len()));
        }
        if self.colors.len() != n {
            return bad(format!("{} colours for {n} vertices", self.colors.len()));
        }
        if let Some(uvs) = &self.uvs {
            if uvs.len() != n {
                return bad(format!("{} uvs for {n} vertices", uvs.len()));
            }
        }
        if let Some((t, tri)) = self
            .triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&i| i as usize >= n))
        {
            return bad(format!("triangle {t} = {tri:?} indexes past {n} vertices"));
        }
        Ok(())
    }

    /// The vertices as f64 vectors, model frame, mm.
    pub fn vertices_mm(&self) -> Vec<Vector3<f64>> {
        self.positions_mm
            .iter()
            .map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
            .collect()
    }

    /// Axis-aligned bounding box of the vertices, mm (zero box at the origin for an empty mesh).
    pub fn bounding_box_mm(&self) -> BoundingBox {
        let mut it = self.vertices_mm().into_iter();
        let Some(first) = it.next() else {
            return BoundingBox {
                min_mm: Vector3::zeros(),
                max_mm: Vector3::zeros(),
            };
        };
        let (mut lo, mut hi) = (first, first);
        for v in it {
            lo = lo.inf(&v);
            hi = hi.sup(&v);
        }
        BoundingBox {
            min_mm: lo,
            max_mm: hi,
        }
    }

    /// Diameter: the largest distance between two vertices, mm (BOP `models_info.json`
    /// `diameter`). Exact: a lower bound `L` from farthest-point sweeps prunes every vertex `p`
    /// with `|p − c| + R < L` (c the bounding-box centre, R the largest `|q − c|`), and the
    /// remaining candidates are compared pairwise.
    pub fn diameter_mm(&self) -> f64 {
        let mut pts = self.vertices_mm();
        pts.sort_by(|a, b| {
            a.iter()
                .zip(b.iter())
                .map(|(x, y)| x.total_cmp(y))
                .find(|o| o.is_ne())
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        pts.dedup();
        if pts.len() < 2 {
            return 0.0;
        }
        let farthest = |from: &Vector3<f64>| {
            pts.iter()
                .map(|p| (p - from).norm_squared())
                .enumerate()
                .fold((0, 0.0), |acc, (i, d)| if d > acc.1 { (i, d) } else { acc })
        };
        // Lower bound: a few farthest-point sweeps.
        let mut best_sq = 0.0f64;
        let mut at = 0;
        for _ in 0..4 {
            let (j, d) = farthest(&pts[at]);
            if d <= best_sq {
                break;
            }
            best_sq = d;
            at = j;
        }
        let bb = self.bounding_box_mm();
        let c = (bb.min_mm + bb.max_mm) / 2.0;
        let radii: Vec<f64> = pts.iter().map(|p| (p - c).norm()).collect();
        let r_max = radii.iter().cloned().fold(0.0, f64::max);
        let lower = best_sq.sqrt();
        let cand: Vec<&Vector3<f64>> = pts
            .iter()
            .zip(&radii)
            .filter(|(_, &r)| r + r_max >= lower - 1e-9)
            .map(|(p, _)| p)
            .collect();
        for (i, p) in cand.iter().enumerate() {
            for q in &cand[i + 1..] {
                let d = (*p - *q).norm_squared();
                if d > best_sq {
                    best_sq = d;
                }
            }
        }
        best_sq.sqrt()
    }
}

/// Area-weighted unit vertex normals (the sum of the unnormalised face normals around each
/// vertex); vertices on no triangle, or only degenerate ones, get (0, 0, 1).
pub fn compute_normals(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut acc = vec![Vector3::<f64>::zeros(); positions.len()];
    let v = |i: u32| {
        let p = positions[i as usize];
        Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
    };
    for t in triangles {
        if t.iter().any(|&i| i as usize >= positions.len()) {
            continue;
        }
        let n = (v(t[1]) - v(t[0])).cross(&(v(t[2]) - v(t[0])));
        for &i in t {
            acc[i as usize] += n;
        }
    }
    acc.into_iter()
        .map(|n| {
            let l = n.norm();
            if l > 0.0 && l.is_finite() {
                [(n.x / l) as f32, (n.y / l) as f32, (n.z / l) as f32]
            } else {
                [0.0, 0.0, 1.0]
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("metapose-mesh-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn cuboid_diameter_and_bbox() {
        let m = Mesh::cuboid_mm([30.0, 40.0, 120.0]);
        let d = m.diameter_mm();
        assert!((d - (30f64.powi(2) + 40f64.powi(2) + 120f64.powi(2)).sqrt()).abs() < 1e-4);
        let bb = m.bounding_box_mm();
        assert!((bb.size_mm() - Vector3::new(30.0, 40.0, 120.0)).norm() < 1e-6);
    }

    #[test]
    fn diameter_matches_brute_force_on_sphere() {
        let m = Mesh::uv_sphere_mm(50.0, 17, 9);
        let v = m.vertices_mm();
        let mut best = 0.0f64;
        for a in &v {
            for b in &v {
                best = best.max((a - b).norm());
            }
        }
        assert!((m.diameter_mm() - best).abs() < 1e-9);
    }

    #[test]
    fn round_trip_binary_with_texture() {
        let mut m = Mesh::cuboid_mm([10.0, 20.0, 30.0]);
        m.colors = (0..m.positions_mm.len())
            .map(|i| [i as u8, 255 - i as u8, 7])
            .collect();
        m.texture = Some(image::RgbImage::from_fn(4, 2, |x, y| {
            image::Rgb([x as u8 * 60, y as u8 * 100, 9])
        }));
        let path = tmp("round_trip.ply");
        m.write_ply(&path).unwrap();
        let r = Mesh::load_ply(&path).unwrap();
        assert_eq!(r, m);
    }

    #[test]
    fn round_trip_without_uvs_computes_nothing_new() {
        let m = Mesh::from_triangles(
            vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            vec![[0, 1, 2]],
        )
        .unwrap();
        assert_eq!(m.normals, vec![[0.0, 0.0, 1.0]; 3]);
        let path = tmp("tri.ply");
        m.write_ply(&path).unwrap();
        assert_eq!(Mesh::load_ply(&path).unwrap(), m);
    }

    #[test]
    fn from_triangles_rejects_bad_index() {
        let e = Mesh::from_triangles(vec![[0.0; 3]; 2], vec![[0, 1, 2]]).unwrap_err();
        assert!(matches!(e, MeshError::InvalidMesh { .. }), "{e}");
    }
}
