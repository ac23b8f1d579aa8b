//! Primitive meshes (mm, centred on the origin): boxes, subdivided rectangles and UV spheres,
//! for the testbed's props and the tests.

use super::Mesh;

impl Mesh {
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
}
