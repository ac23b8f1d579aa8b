//! BOP PLY reading and writing (what is understood: the module docs of [`super`]).

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use super::{compute_normals, Mesh, MeshError};

impl Mesh {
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
                el.props.push(parse_property(path, lineno, words)?);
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

/// The rest of a `property` line: `float x`, or `list uchar int vertex_indices`.
fn parse_property<'a>(
    path: &Path,
    lineno: usize,
    mut words: impl Iterator<Item = &'a str>,
) -> Result<Property, MeshError> {
    let herr = |message: String| MeshError::Header {
        path: path.to_path_buf(),
        line: lineno,
        message,
    };
    let t = words.next().unwrap_or("");
    let (list, ty) = if t == "list" {
        let ct = words.next().unwrap_or("");
        let it = words.next().unwrap_or("");
        let (Some(ct), Some(it)) = (Scalar::parse(ct), Scalar::parse(it)) else {
            return Err(herr(format!("bad list types {ct:?} {it:?}")));
        };
        if !ct.is_integer() {
            return Err(herr(format!("list count type {ct:?} is not integer")));
        }
        (Some(ct), it)
    } else {
        let ty = Scalar::parse(t).ok_or_else(|| herr(format!("unknown property type {t:?}")))?;
        (None, ty)
    };
    let name = words
        .next()
        .ok_or_else(|| herr("property without a name".into()))?;
    Ok(Property {
        name: name.to_string(),
        list,
        ty,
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
    let mut body = open_body(path, &header, &bytes[header.body_start..])?;
    let layout = Layout::resolve(path, &header)?;
    let mut out = Collected::default();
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
            out.positions_mm.reserve(cap);
        } else if is_face {
            out.triangles.reserve(cap);
        }
        for row in 0..el.count {
            read_row(path, &mut body, el, row, &mut row_vals, &mut list_vals)?;
            if is_vertex {
                out.push_vertex(path, &layout, el, row, &row_vals)?;
            } else if is_face {
                out.push_face(path, &layout, row, &list_vals)?;
            }
        }
    }
    // Trailing data after the last element is tolerated (some exporters add blank data).
    Ok((out.into_mesh(), header.texture_file))
}

/// A cursor over the body in the header's format.
fn open_body<'a>(path: &Path, header: &Header, body: &'a [u8]) -> Result<Body<'a>, MeshError> {
    Ok(match header.format {
        Format::Ascii => Body::Ascii {
            tokens: std::str::from_utf8(body)
                .map_err(|_| MeshError::Header {
                    path: path.to_path_buf(),
                    line: 0,
                    message: "ascii PLY body is not valid UTF-8".into(),
                })?
                .split_ascii_whitespace(),
        },
        Format::BinaryLe | Format::BinaryBe => Body::Binary {
            data: body,
            pos: 0,
            big_endian: header.format == Format::BinaryBe,
        },
    })
}

/// Where the properties a mesh needs sit in the vertex and face rows.
struct Layout {
    xyz: [usize; 3],
    normal: Option<[usize; 3]>,
    rgb: Option<[usize; 3]>,
    uv: Option<[usize; 2]>,
    /// The face's `vertex_indices` list and its optional `texcoord` list.
    face: Option<(usize, Option<usize>)>,
    vertex_count: usize,
}

impl Layout {
    fn resolve(path: &Path, header: &Header) -> Result<Self, MeshError> {
        let vertex = header
            .elements
            .iter()
            .find(|e| e.name == "vertex")
            .ok_or_else(|| MeshError::MissingElement {
                path: path.to_path_buf(),
                element: "vertex".into(),
            })?;
        let find = |names: &[&str]| {
            vertex
                .props
                .iter()
                .position(|q| q.list.is_none() && names.contains(&q.name.as_str()))
        };
        let missing = |el: &str, prop: &str| MeshError::MissingProperty {
            path: path.to_path_buf(),
            element: el.into(),
            property: prop.into(),
        };
        let all3 = |v: [Option<usize>; 3]| match v {
            [Some(a), Some(b), Some(c)] => Some([a, b, c]),
            _ => None,
        };
        let xyz = [
            find(&["x"]).ok_or_else(|| missing("vertex", "x"))?,
            find(&["y"]).ok_or_else(|| missing("vertex", "y"))?,
            find(&["z"]).ok_or_else(|| missing("vertex", "z"))?,
        ];
        let normal = all3([find(&["nx"]), find(&["ny"]), find(&["nz"])]);
        let rgb = all3([
            find(&["red", "diffuse_red", "r"]),
            find(&["green", "diffuse_green", "g"]),
            find(&["blue", "diffuse_blue", "b"]),
        ]);
        let uv = match (
            find(&["texture_u", "s", "u", "texture_s"]),
            find(&["texture_v", "t", "v", "texture_t"]),
        ) {
            (Some(a), Some(b)) => Some([a, b]),
            _ => None,
        };
        let face = match header.elements.iter().find(|e| e.name == "face") {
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
        Ok(Self {
            xyz,
            normal,
            rgb,
            uv,
            face,
            vertex_count: vertex.count,
        })
    }
}

/// Reads row `row` of `el`: its scalars into `row_vals` (a list's count stands in for the
/// list) and each list into `list_vals[k]`.
fn read_row(
    path: &Path,
    body: &mut Body<'_>,
    el: &Element,
    row: usize,
    row_vals: &mut Vec<f64>,
    list_vals: &mut Vec<Vec<f64>>,
) -> Result<(), MeshError> {
    row_vals.clear();
    list_vals.resize(el.props.len(), Vec::new());
    for (k, q) in el.props.iter().enumerate() {
        let rerr = |e: ReadErr| match e {
            ReadErr::Eof => MeshError::Truncated {
                path: path.to_path_buf(),
                element: el.name.clone(),
                row,
                property: q.name.clone(),
            },
            ReadErr::Parse(token) => MeshError::Parse {
                path: path.to_path_buf(),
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
                        path: path.to_path_buf(),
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
    Ok(())
}

/// What the rows add up to, before the mesh is assembled.
#[derive(Default)]
struct Collected {
    positions_mm: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    colors: Vec<[u8; 3]>,
    uvs: Vec<[f32; 2]>,
    triangles: Vec<[u32; 3]>,
    /// Per-corner uvs of the triangles (from face `texcoord`), when the faces carry them.
    corner_uvs: Vec<[[f32; 2]; 3]>,
}

impl Collected {
    fn push_vertex(
        &mut self,
        path: &Path,
        layout: &Layout,
        el: &Element,
        row: usize,
        row_vals: &[f64],
    ) -> Result<(), MeshError> {
        let finite = |k: usize| -> Result<f32, MeshError> {
            let v = row_vals[k];
            if v.is_finite() {
                Ok(v as f32)
            } else {
                Err(MeshError::InvalidValue {
                    path: path.to_path_buf(),
                    element: el.name.clone(),
                    row,
                    property: el.props[k].name.clone(),
                    value: v,
                })
            }
        };
        let xyz = layout.xyz;
        self.positions_mm
            .push([finite(xyz[0])?, finite(xyz[1])?, finite(xyz[2])?]);
        if let Some(n) = layout.normal {
            self.normals
                .push([finite(n[0])?, finite(n[1])?, finite(n[2])?]);
        }
        if let Some(c) = layout.rgb {
            self.colors.push(c.map(|k| {
                let v = row_vals[k];
                let v = if el.props[k].ty.is_integer() {
                    v
                } else {
                    v * 255.0
                };
                v.round().clamp(0.0, 255.0) as u8
            }));
        }
        if let Some(t) = layout.uv {
            self.uvs.push([finite(t[0])?, finite(t[1])?]);
        }
        Ok(())
    }

    /// Fan-triangulates face `face` (with its per-corner uvs, if any).
    fn push_face(
        &mut self,
        path: &Path,
        layout: &Layout,
        face: usize,
        list_vals: &[Vec<f64>],
    ) -> Result<(), MeshError> {
        let (vi, tc) = layout
            .face
            .expect("face props resolved when a face element exists");
        let bad = |message: String| MeshError::BadFace {
            path: path.to_path_buf(),
            face,
            message,
        };
        let idx = &list_vals[vi];
        if idx.len() < 3 {
            return Err(bad(format!(
                "{} vertex indices (at least 3 needed)",
                idx.len()
            )));
        }
        let vertex_count = layout.vertex_count;
        let mut ids = Vec::with_capacity(idx.len());
        for &i in idx {
            if !(i >= 0.0 && (i as usize) < vertex_count) || i.fract() != 0.0 {
                return Err(MeshError::IndexOutOfRange {
                    path: path.to_path_buf(),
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
                    return Err(bad(format!(
                        "texcoord has {} values for {} corners",
                        t.len(),
                        ids.len()
                    )));
                }
                Some(t)
            }
            _ => None,
        };
        for k in 1..ids.len() - 1 {
            self.triangles.push([ids[0], ids[k], ids[k + 1]]);
            if let Some(t) = tcs {
                let c = |j: usize| [t[2 * j] as f32, t[2 * j + 1] as f32];
                self.corner_uvs.push([c(0), c(k), c(k + 1)]);
            }
        }
        if tcs.is_none() && !self.corner_uvs.is_empty() {
            return Err(bad("some faces have texcoord and this one has none".into()));
        }
        Ok(())
    }

    /// The mesh: white without colours, per-corner uvs split into vertices, normals computed
    /// when the file has none.
    fn into_mesh(self) -> Mesh {
        let n = self.positions_mm.len();
        let colors = if self.colors.is_empty() {
            vec![[255; 3]; n]
        } else {
            self.colors
        };
        let mut mesh = Mesh {
            positions_mm: self.positions_mm,
            normals: self.normals,
            colors,
            uvs: (!self.uvs.is_empty()).then_some(self.uvs),
            texture: None,
            triangles: self.triangles,
        };
        if !self.corner_uvs.is_empty() {
            mesh = split_corner_uvs(mesh, &self.corner_uvs);
        }
        if mesh.normals.len() != mesh.positions_mm.len() {
            mesh.normals = compute_normals(&mesh.positions_mm, &mesh.triangles);
        }
        mesh
    }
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
