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
//! This module has no GPU dependency; [`crate::render`] uploads a [`Mesh`] to the GPU.

use std::collections::HashMap;
use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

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

    /// An axis-aligned box centred on the origin with the given extents (mm), 24 vertices
    /// (flat normals), white.
    pub fn cuboid_mm(size_mm: [f32; 3]) -> Self {
        let h = size_mm.map(|s| s / 2.0);
        let mut positions_mm = Vec::with_capacity(24);
        let mut normals = Vec::with_capacity(24);
        let mut uvs = Vec::with_capacity(24);
        let mut triangles = Vec::with_capacity(12);
        for axis in 0..3 {
            for sign in [-1.0f32, 1.0] {
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                let base = positions_mm.len() as u32;
                for (k, (sa, sb)) in [(-1.0f32, -1.0f32), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                    .into_iter()
                    .enumerate()
                {
                    let mut p = [0.0f32; 3];
                    p[axis] = sign * h[axis];
                    p[a] = sa * h[a];
                    p[b] = sb * h[b];
                    positions_mm.push(p);
                    let mut nrm = [0.0f32; 3];
                    nrm[axis] = sign;
                    normals.push(nrm);
                    uvs.push([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]][k]);
                }
                triangles.push([base, base + 1, base + 2]);
                triangles.push([base, base + 2, base + 3]);
            }
        }
        Mesh {
            colors: vec![[255; 3]; positions_mm.len()],
            positions_mm,
            normals,
            uvs: Some(uvs),
            texture: None,
            triangles,
        }
    }

    /// A rectangle in the model's z = 0 plane, centred on the origin, `width_mm` along x and
    /// `height_mm` along y, normal +z, uv (0, 0) at (−w/2, −h/2) and (1, 1) at (w/2, h/2),
    /// subdivided into `cells × cells` quads. White, untextured (set `texture` yourself).
    pub fn rectangle_mm(width_mm: f32, height_mm: f32, cells: u32) -> Self {
        let cells = cells.max(1);
        let n = cells + 1;
        let mut positions_mm = Vec::with_capacity((n * n) as usize);
        let mut uvs = Vec::with_capacity((n * n) as usize);
        for j in 0..n {
            for i in 0..n {
                let (u, v) = (i as f32 / cells as f32, j as f32 / cells as f32);
                positions_mm.push([(u - 0.5) * width_mm, (v - 0.5) * height_mm, 0.0]);
                uvs.push([u, v]);
            }
        }
        let mut triangles = Vec::with_capacity((2 * cells * cells) as usize);
        for j in 0..cells {
            for i in 0..cells {
                let a = j * n + i;
                triangles.push([a, a + 1, a + n + 1]);
                triangles.push([a, a + n + 1, a + n]);
            }
        }
        let count = positions_mm.len();
        Mesh {
            positions_mm,
            normals: vec![[0.0, 0.0, 1.0]; count],
            colors: vec![[255; 3]; count],
            uvs: Some(uvs),
            texture: None,
            triangles,
        }
    }

    /// A UV sphere of the given radius (mm) centred on the origin, `2·rings·segments`
    /// triangles (approximately), white.
    pub fn uv_sphere_mm(radius_mm: f32, segments: u32, rings: u32) -> Self {
        let (segments, rings) = (segments.max(3), rings.max(2));
        let mut positions_mm = Vec::new();
        let mut normals = Vec::new();
        let mut uvs = Vec::new();
        for r in 0..=rings {
            let theta = std::f32::consts::PI * r as f32 / rings as f32;
            for s in 0..=segments {
                let phi = 2.0 * std::f32::consts::PI * s as f32 / segments as f32;
                let n = [
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                ];
                positions_mm.push(n.map(|c| c * radius_mm));
                normals.push(n);
                uvs.push([s as f32 / segments as f32, 1.0 - r as f32 / rings as f32]);
            }
        }
        let mut triangles = Vec::new();
        let row = segments + 1;
        for r in 0..rings {
            for s in 0..segments {
                let a = r * row + s;
                if r != 0 {
                    triangles.push([a, a + 1, a + row + 1]);
                }
                if r != rings - 1 {
                    triangles.push([a, a + row + 1, a + row]);
                }
            }
        }
        let count = positions_mm.len();
        Mesh {
            positions_mm,
            normals,
            colors: vec![[255; 3]; count],
            uvs: Some(uvs),
            texture: None,
            triangles,
        }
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

    /// Reads a BOP PLY file (see the module docs for what is understood). Normals are computed
    /// (area-weighted) when the file has none; colours are white when it has none; a texture
    /// named by `comment TextureFile` is loaded from beside the PLY.
    ///
    /// # Errors
    /// A [`MeshError`] naming the file and the element / property at fault.
    pub fn load_ply(path: &Path) -> Result<Mesh, MeshError> {
        let bytes = std::fs::read(path).map_err(|source| MeshError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut mesh = parse_ply(path, &bytes)?;
        if let Some(name) = mesh.1 {
            let texture = path.parent().unwrap_or(Path::new(".")).join(&name);
            let img = image::open(&texture).map_err(|source| MeshError::Texture {
                path: path.to_path_buf(),
                texture: texture.clone(),
                source,
            })?;
            mesh.0.texture = Some(img.to_rgb8());
        }
        Ok(mesh.0)
    }

    /// Parses PLY bytes (as [`Mesh::load_ply`], but a texture is only named, not loaded);
    /// `path` is used in error messages. Returns the mesh and the `TextureFile` name, if any.
    ///
    /// # Errors
    /// As [`Mesh::load_ply`].
    pub fn parse_ply(path: &Path, bytes: &[u8]) -> Result<(Mesh, Option<String>), MeshError> {
        parse_ply(path, bytes)
    }

    /// Writes the mesh as a binary little-endian BOP PLY: `float x y z nx ny nz`,
    /// `uchar red green blue`, `float texture_u texture_v` when there are uvs, faces as
    /// `list uchar int vertex_indices`. When there is a texture it is written as PNG beside the
    /// PLY (`<stem>.png`) and named in a `comment TextureFile` line.
    ///
    /// # Errors
    /// [`MeshError::InvalidMesh`] for an inconsistent mesh, [`MeshError::Write`] for I/O.
    pub fn write_ply(&self, path: &Path) -> Result<(), MeshError> {
        self.validate()?;
        let normals = if self.normals.len() == self.positions_mm.len() {
            self.normals.clone()
        } else {
            compute_normals(&self.positions_mm, &self.triangles)
        };
        let werr = |p: &Path| {
            let p = p.to_path_buf();
            move |source| MeshError::Write { path: p, source }
        };
        let mut header = String::from("ply\nformat binary_little_endian 1.0\n");
        if let Some(tex) = &self.texture {
            let stem = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "texture".into());
            let name = format!("{stem}.png");
            let tex_path = path.parent().unwrap_or(Path::new(".")).join(&name);
            tex.save_with_format(&tex_path, image::ImageFormat::Png)
                .map_err(|e| MeshError::Write {
                    path: tex_path.clone(),
                    source: std::io::Error::other(e),
                })?;
            header.push_str(&format!("comment TextureFile {name}\n"));
        }
        header.push_str(&format!("element vertex {}\n", self.positions_mm.len()));
        for p in ["x", "y", "z", "nx", "ny", "nz"] {
            header.push_str(&format!("property float {p}\n"));
        }
        for p in ["red", "green", "blue"] {
            header.push_str(&format!("property uchar {p}\n"));
        }
        if self.uvs.is_some() {
            header.push_str("property float texture_u\nproperty float texture_v\n");
        }
        header.push_str(&format!(
            "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
            self.triangles.len()
        ));
        let stride = 24 + 3 + if self.uvs.is_some() { 8 } else { 0 };
        let mut out =
            Vec::with_capacity(header.len() + stride * normals.len() + 13 * self.triangles.len());
        out.extend_from_slice(header.as_bytes());
        for i in 0..self.positions_mm.len() {
            for v in self.positions_mm[i].iter().chain(&normals[i]) {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out.extend_from_slice(&self.colors[i]);
            if let Some(uvs) = &self.uvs {
                for v in &uvs[i] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        for t in &self.triangles {
            out.push(3);
            for &i in t {
                out.extend_from_slice(&(i as i32).to_le_bytes());
            }
        }
        let mut f = std::fs::File::create(path).map_err(werr(path))?;
        f.write_all(&out).map_err(werr(path))?;
        Ok(())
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

// ---------------------------------------------------------------------------------------------
// PLY parsing

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    /// `Some(count type)` for a list property.
    list: Option<Scalar>,
    ty: Scalar,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Format {
    Ascii,
    BinaryLe,
    BinaryBe,
}

struct Header {
    format: Format,
    elements: Vec<Element>,
    texture_file: Option<String>,
    body_start: usize,
}

fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header, MeshError> {
    let herr = |line: usize, message: String| MeshError::Header {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut pos = 0usize;
    let mut lineno = 0usize;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut texture_file = None;
    loop {
        lineno += 1;
        let Some(rel) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(herr(
                lineno,
                if lineno == 1 && bytes.is_empty() {
                    "empty file".into()
                } else {
                    "header ends without `end_header`".into()
                },
            ));
        };
        let raw = &bytes[pos..pos + rel];
        pos += rel + 1;
        let line = std::str::from_utf8(raw)
            .map_err(|_| herr(lineno, "header line is not text".into()))?
            .trim_end_matches('\r');
        let mut words = line.split_whitespace();
        let first = words.next().unwrap_or("");
        if lineno == 1 {
            if line.trim() != "ply" {
                return Err(herr(
                    1,
                    format!("expected `ply`, found {:?}", truncate(line)),
                ));
            }
            continue;
        }
        match first {
            "" => {}
            "format" => {
                let f = words.next().unwrap_or("");
                let version = words.next().unwrap_or("");
                format = Some(match f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLe,
                    "binary_big_endian" => Format::BinaryBe,
                    _ => return Err(herr(lineno, format!("unknown format {f:?}"))),
                });
                if !version.starts_with('1') {
                    return Err(herr(lineno, format!("unsupported version {version:?}")));
                }
            }
            "comment" => {
                let rest: Vec<&str> = words.collect();
                if rest.first() == Some(&"TextureFile") && rest.len() >= 2 {
                    texture_file = Some(rest[1..].join(" "));
                }
            }
            "obj_info" => {}
            "element" => {
                let name = words
                    .next()
                    .ok_or_else(|| herr(lineno, "element without a name".into()))?;
                let count = words
                    .next()
                    .and_then(|c| c.parse::<usize>().ok())
                    .ok_or_else(|| herr(lineno, format!("element `{name}` has no valid count")))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            "property" => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| herr(lineno, "property before any element".into()))?;
                let t = words.next().unwrap_or("");
                let prop = if t == "list" {
                    let ct = words.next().unwrap_or("");
                    let it = words.next().unwrap_or("");
                    let (Some(ct), Some(it)) = (Scalar::parse(ct), Scalar::parse(it)) else {
                        return Err(herr(lineno, format!("bad list types {ct:?} {it:?}")));
                    };
                    if !ct.is_integer() {
                        return Err(herr(
                            lineno,
                            format!("list count type {ct:?} is not integer"),
                        ));
                    }
                    Property {
                        name: String::new(),
                        list: Some(ct),
                        ty: it,
                    }
                } else {
                    let ty = Scalar::parse(t)
                        .ok_or_else(|| herr(lineno, format!("unknown property type {t:?}")))?;
                    Property {
                        name: String::new(),
                        list: None,
                        ty,
                    }
                };
                let name = words
                    .next()
                    .ok_or_else(|| herr(lineno, "property without a name".into()))?;
                el.props.push(Property {
                    name: name.to_string(),
                    ..prop
                });
            }
            "end_header" => break,
            other => {
                return Err(herr(
                    lineno,
                    format!("unknown header keyword {:?}", truncate(other)),
                ))
            }
        }
    }
    let format = format.ok_or_else(|| herr(2, "no `format` line".into()))?;
    Ok(Header {
        format,
        elements,
        texture_file,
        body_start: pos,
    })
}

fn truncate(s: &str) -> String {
    s.chars().take(40).collect()
}

/// A cursor over the body that yields values as f64.
enum Body<'a> {
    Binary {
        data: &'a [u8],
        pos: usize,
        big_endian: bool,
    },
    Ascii {
        tokens: std::str::SplitAsciiWhitespace<'a>,
    },
}

enum ReadErr {
    Eof,
    Parse(String),
}

impl Body<'_> {
    fn read(&mut self, ty: Scalar) -> Result<f64, ReadErr> {
        match self {
            Body::Binary {
                data,
                pos,
                big_endian,
            } => {
                let n = ty.size();
                let b = data.get(*pos..*pos + n).ok_or(ReadErr::Eof)?;
                *pos += n;
                let be = *big_endian;
                macro_rules! num {
                    ($t:ty) => {{
                        let arr = b.try_into().map_err(|_| ReadErr::Eof)?;
                        (if be {
                            <$t>::from_be_bytes(arr)
                        } else {
                            <$t>::from_le_bytes(arr)
                        }) as f64
                    }};
                }
                Ok(match ty {
                    Scalar::I8 => b[0] as i8 as f64,
                    Scalar::U8 => b[0] as f64,
                    Scalar::I16 => num!(i16),
                    Scalar::U16 => num!(u16),
                    Scalar::I32 => num!(i32),
                    Scalar::U32 => num!(u32),
                    Scalar::F32 => num!(f32),
                    Scalar::F64 => num!(f64),
                })
            }
            Body::Ascii { tokens } => {
                let t = tokens.next().ok_or(ReadErr::Eof)?;
                let v = if ty.is_integer() {
                    t.parse::<i64>().map(|v| v as f64).ok()
                } else {
                    t.parse::<f64>().ok()
                };
                v.ok_or_else(|| ReadErr::Parse(truncate(t)))
            }
        }
    }

    fn remaining_bytes(&self) -> usize {
        match self {
            Body::Binary { data, pos, .. } => data.len().saturating_sub(*pos),
            Body::Ascii { .. } => usize::MAX,
        }
    }
}

fn parse_ply(path: &Path, bytes: &[u8]) -> Result<(Mesh, Option<String>), MeshError> {
    let header = parse_header(path, bytes)?;
    let body_bytes = &bytes[header.body_start..];
    let mut body = match header.format {
        Format::Ascii => Body::Ascii {
            tokens: std::str::from_utf8(body_bytes)
                .map_err(|_| MeshError::Header {
                    path: path.to_path_buf(),
                    line: 0,
                    message: "ascii PLY body is not valid UTF-8".into(),
                })?
                .split_ascii_whitespace(),
        },
        Format::BinaryLe | Format::BinaryBe => Body::Binary {
            data: body_bytes,
            pos: 0,
            big_endian: header.format == Format::BinaryBe,
        },
    };
    let p = || path.to_path_buf();
    let vertex_el = header
        .elements
        .iter()
        .find(|e| e.name == "vertex")
        .ok_or_else(|| MeshError::MissingElement {
            path: p(),
            element: "vertex".into(),
        })?;
    let face_el = header.elements.iter().find(|e| e.name == "face");
    // Resolve vertex property indices.
    let find = |el: &Element, names: &[&str]| {
        el.props
            .iter()
            .position(|q| q.list.is_none() && names.contains(&q.name.as_str()))
    };
    let missing = |el: &str, prop: &str| MeshError::MissingProperty {
        path: p(),
        element: el.into(),
        property: prop.into(),
    };
    let xyz = [
        find(vertex_el, &["x"]).ok_or_else(|| missing("vertex", "x"))?,
        find(vertex_el, &["y"]).ok_or_else(|| missing("vertex", "y"))?,
        find(vertex_el, &["z"]).ok_or_else(|| missing("vertex", "z"))?,
    ];
    let nrm = [
        find(vertex_el, &["nx"]),
        find(vertex_el, &["ny"]),
        find(vertex_el, &["nz"]),
    ];
    let nrm = match nrm {
        [Some(a), Some(b), Some(c)] => Some([a, b, c]),
        _ => None,
    };
    let rgb = [
        find(vertex_el, &["red", "diffuse_red", "r"]),
        find(vertex_el, &["green", "diffuse_green", "g"]),
        find(vertex_el, &["blue", "diffuse_blue", "b"]),
    ];
    let rgb = match rgb {
        [Some(a), Some(b), Some(c)] => Some([a, b, c]),
        _ => None,
    };
    let uv = match (
        find(vertex_el, &["texture_u", "s", "u", "texture_s"]),
        find(vertex_el, &["texture_v", "t", "v", "texture_t"]),
    ) {
        (Some(a), Some(b)) => Some([a, b]),
        _ => None,
    };
    let face_props = match face_el {
        Some(f) => {
            let vi = f
                .props
                .iter()
                .position(|q| {
                    q.list.is_some() && (q.name == "vertex_indices" || q.name == "vertex_index")
                })
                .ok_or_else(|| missing("face", "vertex_indices"))?;
            let tc = f
                .props
                .iter()
                .position(|q| q.list.is_some() && q.name == "texcoord");
            Some((vi, tc))
        }
        None => None,
    };

    let mut positions_mm = Vec::new();
    let mut normals = Vec::new();
    let mut colors = Vec::new();
    let mut uvs = Vec::new();
    // Triangles with optional per-corner uvs (from face `texcoord`).
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut corner_uvs: Vec<[[f32; 2]; 3]> = Vec::new();
    let mut row_vals: Vec<f64> = Vec::new();
    let mut list_vals: Vec<Vec<f64>> = Vec::new();

    for el in &header.elements {
        let min_row: usize = el
            .props
            .iter()
            .map(|q| q.list.map_or(q.ty.size(), |c| c.size()))
            .sum();
        let cap = if min_row == 0 {
            0
        } else {
            el.count.min(body.remaining_bytes() / min_row.max(1))
        };
        let is_vertex = el.name == "vertex";
        let is_face = el.name == "face";
        if is_vertex {
            positions_mm.reserve(cap);
        } else if is_face {
            triangles.reserve(cap);
        }
        for row in 0..el.count {
            row_vals.clear();
            list_vals.resize(el.props.len(), Vec::new());
            for (k, q) in el.props.iter().enumerate() {
                let rerr = |e: ReadErr| match e {
                    ReadErr::Eof => MeshError::Truncated {
                        path: p(),
                        element: el.name.clone(),
                        row,
                        property: q.name.clone(),
                    },
                    ReadErr::Parse(token) => MeshError::Parse {
                        path: p(),
                        element: el.name.clone(),
                        row,
                        property: q.name.clone(),
                        token,
                    },
                };
                match q.list {
                    None => row_vals.push(body.read(q.ty).map_err(rerr)?),
                    Some(ct) => {
                        let n = body.read(ct).map_err(rerr)?;
                        if n < 0.0 {
                            return Err(MeshError::InvalidValue {
                                path: p(),
                                element: el.name.clone(),
                                row,
                                property: q.name.clone(),
                                value: n,
                            });
                        }
                        row_vals.push(n);
                        let lv = &mut list_vals[k];
                        lv.clear();
                        for _ in 0..n as usize {
                            lv.push(body.read(q.ty).map_err(rerr)?);
                        }
                    }
                }
            }
            let finite = |k: usize| -> Result<f32, MeshError> {
                let v = row_vals[k];
                if v.is_finite() {
                    Ok(v as f32)
                } else {
                    Err(MeshError::InvalidValue {
                        path: p(),
                        element: el.name.clone(),
                        row,
                        property: el.props[k].name.clone(),
                        value: v,
                    })
                }
            };
            if is_vertex {
                positions_mm.push([finite(xyz[0])?, finite(xyz[1])?, finite(xyz[2])?]);
                if let Some(n) = nrm {
                    normals.push([finite(n[0])?, finite(n[1])?, finite(n[2])?]);
                }
                if let Some(c) = rgb {
                    colors.push(c.map(|k| {
                        let v = row_vals[k];
                        let v = if el.props[k].ty.is_integer() {
                            v
                        } else {
                            v * 255.0
                        };
                        v.round().clamp(0.0, 255.0) as u8
                    }));
                }
                if let Some(t) = uv {
                    uvs.push([finite(t[0])?, finite(t[1])?]);
                }
            } else if is_face {
                let (vi, tc) = face_props.expect("face props resolved when a face element exists");
                let idx = &list_vals[vi];
                let face = row;
                if idx.len() < 3 {
                    return Err(MeshError::BadFace {
                        path: p(),
                        face,
                        message: format!("{} vertex indices (at least 3 needed)", idx.len()),
                    });
                }
                let vertex_count = vertex_el.count;
                let mut ids = Vec::with_capacity(idx.len());
                for &i in idx {
                    if !(i >= 0.0 && (i as usize) < vertex_count) || i.fract() != 0.0 {
                        return Err(MeshError::IndexOutOfRange {
                            path: p(),
                            face,
                            index: i as i64,
                            vertex_count,
                        });
                    }
                    ids.push(i as u32);
                }
                let tcs = match tc {
                    Some(tk) if !list_vals[tk].is_empty() => {
                        let t = &list_vals[tk];
                        if t.len() != 2 * ids.len() {
                            return Err(MeshError::BadFace {
                                path: p(),
                                face,
                                message: format!(
                                    "texcoord has {} values for {} corners",
                                    t.len(),
                                    ids.len()
                                ),
                            });
                        }
                        Some(t.clone())
                    }
                    _ => None,
                };
                for k in 1..ids.len() - 1 {
                    triangles.push([ids[0], ids[k], ids[k + 1]]);
                    if let Some(t) = &tcs {
                        let c = |j: usize| [t[2 * j] as f32, t[2 * j + 1] as f32];
                        corner_uvs.push([c(0), c(k), c(k + 1)]);
                    }
                }
                if tcs.is_none() && !corner_uvs.is_empty() {
                    return Err(MeshError::BadFace {
                        path: p(),
                        face,
                        message: "some faces have texcoord and this one has none".into(),
                    });
                }
            }
        }
    }
    if let Body::Ascii { tokens } = &mut body {
        // Trailing garbage is tolerated (some exporters add blank data), nothing to do.
        let _ = tokens;
    }

    let n = positions_mm.len();
    if colors.is_empty() {
        colors = vec![[255; 3]; n];
    }
    let mut mesh = Mesh {
        positions_mm,
        normals,
        colors,
        uvs: (!uvs.is_empty()).then_some(uvs),
        texture: None,
        triangles,
    };
    if !corner_uvs.is_empty() {
        mesh = split_corner_uvs(mesh, &corner_uvs);
    }
    if mesh.normals.len() != mesh.positions_mm.len() {
        mesh.normals = compute_normals(&mesh.positions_mm, &mesh.triangles);
    }
    Ok((mesh, header.texture_file))
}

/// Turns per-corner texture coordinates into per-vertex ones, duplicating a vertex for each
/// distinct uv it is seen with.
fn split_corner_uvs(mesh: Mesh, corner_uvs: &[[[f32; 2]; 3]]) -> Mesh {
    let had_normals = mesh.normals.len() == mesh.positions_mm.len();
    let mut map: HashMap<(u32, u32, u32), u32> = HashMap::new();
    let mut out = Mesh {
        positions_mm: Vec::new(),
        normals: Vec::new(),
        colors: Vec::new(),
        uvs: Some(Vec::new()),
        texture: None,
        triangles: Vec::with_capacity(mesh.triangles.len()),
    };
    for (t, cuv) in mesh.triangles.iter().zip(corner_uvs) {
        let mut nt = [0u32; 3];
        for j in 0..3 {
            let v = t[j];
            let uv = cuv[j];
            let key = (v, uv[0].to_bits(), uv[1].to_bits());
            nt[j] = *map.entry(key).or_insert_with(|| {
                let id = out.positions_mm.len() as u32;
                out.positions_mm.push(mesh.positions_mm[v as usize]);
                out.colors.push(mesh.colors[v as usize]);
                if had_normals {
                    out.normals.push(mesh.normals[v as usize]);
                }
                if let Some(u) = out.uvs.as_mut() {
                    u.push(uv);
                }
                id
            });
        }
        out.triangles.push(nt);
    }
    if !had_normals {
        // Normals from the original topology (the split would crease the uv seams).
        let orig = compute_normals(&mesh.positions_mm, &mesh.triangles);
        let mut normals = vec![[0.0; 3]; out.positions_mm.len()];
        for ((v, _, _), id) in &map {
            normals[*id as usize] = orig[*v as usize];
        }
        out.normals = normals;
    }
    out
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
