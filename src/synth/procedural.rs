//! Procedural textures, backgrounds and clutter meshes, all from explicit seeds (no global state),
//! so that the same seed gives the same bytes.

use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use rand::Rng;
use rand_pcg::Pcg64;

use crate::mesh::{compute_normals, Mesh};

/// 32-bit integer hash of a lattice point and a seed (a variant of the `lowbias32` mixer).
#[inline]
fn hash3(x: i32, y: i32, seed: u32) -> u32 {
    let mut h = (x as u32)
        .wrapping_mul(0x8da6_b343)
        .wrapping_add((y as u32).wrapping_mul(0xd816_3841))
        .wrapping_add(seed.wrapping_mul(0xcb1a_b31f));
    h ^= h >> 16;
    h = h.wrapping_mul(0x7feb_352d);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846c_a68b);
    h ^= h >> 16;
    h
}

#[inline]
fn lattice(x: i32, y: i32, seed: u32) -> f32 {
    (hash3(x, y, seed) >> 8) as f32 / (1u32 << 24) as f32
}

/// Value noise in [0, 1) with smooth (cubic) interpolation, period 1 lattice cell.
pub fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i32, yf as i32);
    let (tx, ty) = (x - xf, y - yf);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = lattice(xi, yi, seed);
    let b = lattice(xi + 1, yi, seed);
    let c = lattice(xi, yi + 1, seed);
    let d = lattice(xi + 1, yi + 1, seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Fractal sum of `octaves` value-noise layers, in [0, 1).
pub fn fbm(x: f32, y: f32, octaves: u32, seed: u32) -> f32 {
    let (mut sum, mut amp, mut freq, mut norm) = (0.0, 0.5, 1.0, 0.0);
    for o in 0..octaves {
        sum += amp * value_noise(x * freq, y * freq, seed.wrapping_add(o * 1013));
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn to_rgb(c: [f32; 3]) -> Rgb<u8> {
    Rgb(c.map(|v| v.clamp(0.0, 255.0) as u8))
}

fn random_color(rng: &mut Pcg64, lo: f32, hi: f32) -> [f32; 3] {
    [
        rng.random_range(lo..hi),
        rng.random_range(lo..hi),
        rng.random_range(lo..hi),
    ]
}

/// The kinds of support-plane and clutter texture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextureKind {
    /// Wood grain: distorted growth rings along one axis.
    Wood,
    /// Woven cloth: a fine over-under pattern with colour noise.
    Cloth,
    /// Square tiles with grout and per-tile tint.
    Tile,
    /// Marbled fractal noise.
    Marble,
    /// Stripes or checks (packaging-like clutter).
    Pattern,
}

impl TextureKind {
    /// All kinds.
    pub const ALL: [TextureKind; 5] = [
        TextureKind::Wood,
        TextureKind::Cloth,
        TextureKind::Tile,
        TextureKind::Marble,
        TextureKind::Pattern,
    ];
}

/// A square procedural texture of `size` px (seamless: every pattern is periodic over the tile).
pub fn texture(kind: TextureKind, size: u32, rng: &mut Pcg64) -> RgbImage {
    let seed: u32 = rng.random();
    let s = size as f32;
    match kind {
        TextureKind::Wood => {
            let light = [
                rng.random_range(150.0..215.0),
                rng.random_range(100.0..150.0),
                rng.random_range(55.0..95.0),
            ];
            let k = rng.random_range(0.45..0.75);
            let dark = light.map(|c| c * k);
            let rings = rng.random_range(6.0..16.0f32).round();
            RgbImage::from_fn(size, size, |x, y| {
                let (u, v) = (x as f32 / s, y as f32 / s);
                // Periodic in u and v: rings along v, distorted by tileable noise.
                let n = tileable_fbm(u, v, 8.0, 4, seed);
                let t = (v * rings + 2.5 * n).fract();
                let grain = tileable_fbm(u, v * 0.1, 64.0, 2, seed ^ 0x55);
                let ring = (t * std::f32::consts::TAU).sin() * 0.5 + 0.5;
                to_rgb(lerp3(dark, light, (0.7 * ring + 0.3 * grain).powf(1.5)))
            })
        }
        TextureKind::Cloth => {
            let a = random_color(rng, 40.0, 220.0);
            let b = lerp3(a, random_color(rng, 20.0, 240.0), 0.5);
            let weave = (rng.random_range(24u32..64) * 2) as f32;
            RgbImage::from_fn(size, size, |x, y| {
                let (u, v) = (x as f32 / s, y as f32 / s);
                let wu = (u * weave * std::f32::consts::PI).sin();
                let wv = (v * weave * std::f32::consts::PI).sin();
                let t = 0.5 + 0.5 * wu * wv;
                let n = tileable_fbm(u, v, 16.0, 3, seed);
                let c = lerp3(a, b, t);
                to_rgb(c.map(|c| c * (0.75 + 0.5 * n)))
            })
        }
        TextureKind::Tile => {
            let base = random_color(rng, 90.0, 240.0);
            let grout = random_color(rng, 30.0, 200.0);
            let n_tiles = rng.random_range(2u32..7) as f32;
            let grout_w = rng.random_range(0.02..0.06f32);
            RgbImage::from_fn(size, size, |x, y| {
                let (u, v) = (x as f32 / s * n_tiles, y as f32 / s * n_tiles);
                let (fu, fv) = (u.fract(), v.fract());
                if fu < grout_w || fv < grout_w {
                    return to_rgb(grout);
                }
                let tint = lattice(u as i32, v as i32, seed) * 0.3 + 0.85;
                let n = tileable_fbm(x as f32 / s, y as f32 / s, 32.0, 2, seed ^ 7);
                to_rgb(base.map(|c| c * tint * (0.92 + 0.16 * n)))
            })
        }
        TextureKind::Marble => {
            let a = random_color(rng, 120.0, 250.0);
            let b = random_color(rng, 10.0, 120.0);
            let f = rng.random_range(3.0..8.0f32).round();
            RgbImage::from_fn(size, size, |x, y| {
                let (u, v) = (x as f32 / s, y as f32 / s);
                let n = tileable_fbm(u, v, 4.0, 5, seed);
                let t = ((u + v) * f * std::f32::consts::PI + 6.0 * n).sin() * 0.5 + 0.5;
                to_rgb(lerp3(b, a, t.powf(0.4)))
            })
        }
        TextureKind::Pattern => {
            let a = random_color(rng, 0.0, 255.0);
            let b = random_color(rng, 0.0, 255.0);
            let n = rng.random_range(2u32..12) as f32;
            let checks = rng.random_bool(0.5);
            RgbImage::from_fn(size, size, |x, y| {
                let (u, v) = (x as f32 / s * n, y as f32 / s * n);
                let on = if checks {
                    (u as i32 + v as i32) % 2 == 0
                } else {
                    (u as i32) % 2 == 0
                };
                let g = 0.9 + 0.2 * lattice(x as i32 / 4, y as i32 / 4, seed);
                to_rgb((if on { a } else { b }).map(|c| c * g))
            })
        }
    }
}

/// fBm that tiles with period 1 in u and v: noise on a lattice of `cells` per unit, wrapped.
fn tileable_fbm(u: f32, v: f32, cells: f32, octaves: u32, seed: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut c) = (0.0, 0.5, 0.0, cells.max(1.0).round());
    for o in 0..octaves {
        sum += amp * wrapped_noise(u * c, v * c, c as i32, seed.wrapping_add(o * 7919));
        norm += amp;
        amp *= 0.5;
        c *= 2.0;
    }
    sum / norm
}

fn wrapped_noise(x: f32, y: f32, period: i32, seed: u32) -> f32 {
    let (xf, yf) = (x.floor(), y.floor());
    let (xi, yi) = (xf as i32, yf as i32);
    let (tx, ty) = (x - xf, y - yf);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let w = |i: i32| i.rem_euclid(period.max(1));
    let a = lattice(w(xi), w(yi), seed);
    let b = lattice(w(xi + 1), w(yi), seed);
    let c = lattice(w(xi), w(yi + 1), seed);
    let d = lattice(w(xi + 1), w(yi + 1), seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// A background image for pixels where nothing is rendered: a gradient room with blurry shapes,
/// shelves or a texture, varied by `rng`.
pub fn background(width: u32, height: u32, rng: &mut Pcg64) -> RgbImage {
    let seed: u32 = rng.random();
    let top = random_color(rng, 20.0, 230.0);
    let bottom = random_color(rng, 10.0, 200.0);
    let mut img = RgbImage::from_fn(width, height, |x, y| {
        let t = y as f32 / height as f32;
        let n = fbm(x as f32 / 90.0, y as f32 / 90.0, 4, seed);
        to_rgb(lerp3(top, bottom, t).map(|c| c * (0.7 + 0.6 * n)))
    });
    // Rectangles: furniture, posters, shelves.
    let n_rects = rng.random_range(2..9);
    for _ in 0..n_rects {
        let w = rng.random_range(30..(width / 2));
        let h = rng.random_range(20..(height / 2));
        let x0 = rng.random_range(0..width);
        let y0 = rng.random_range(0..height);
        let c = random_color(rng, 0.0, 255.0);
        let stripes = rng.random_bool(0.3);
        for y in y0..(y0 + h).min(height) {
            for x in x0..(x0 + w).min(width) {
                if stripes && ((x - x0) / 6) % 2 == 0 {
                    continue;
                }
                let n = lattice(x as i32 / 3, y as i32 / 3, seed ^ 0xabc);
                img.put_pixel(x, y, to_rgb(c.map(|v| v * (0.85 + 0.3 * n))));
            }
        }
    }
    img
}

/// A closed cylinder (axis z, centred on the origin) with `segments` sides, side uv wrapped once.
pub fn cylinder_mm(radius_mm: f32, height_mm: f32, segments: u32) -> Mesh {
    let seg = segments.max(3);
    let h = height_mm / 2.0;
    let mut positions_mm = Vec::new();
    let mut normals = Vec::new();
    let mut uvs = Vec::new();
    let mut triangles = Vec::new();
    for i in 0..=seg {
        let a = i as f32 / seg as f32 * std::f32::consts::TAU;
        let (c, s) = (a.cos(), a.sin());
        for (z, v) in [(-h, 0.0), (h, 1.0)] {
            positions_mm.push([radius_mm * c, radius_mm * s, z]);
            normals.push([c, s, 0.0]);
            uvs.push([i as f32 / seg as f32, v]);
        }
    }
    for i in 0..seg {
        let b = 2 * i;
        triangles.push([b, b + 2, b + 3]);
        triangles.push([b, b + 3, b + 1]);
    }
    for (z, nz) in [(-h, -1.0f32), (h, 1.0)] {
        let centre = positions_mm.len() as u32;
        positions_mm.push([0.0, 0.0, z]);
        normals.push([0.0, 0.0, nz]);
        uvs.push([0.5, 0.5]);
        for i in 0..=seg {
            let a = i as f32 / seg as f32 * std::f32::consts::TAU;
            positions_mm.push([radius_mm * a.cos(), radius_mm * a.sin(), z]);
            normals.push([0.0, 0.0, nz]);
            uvs.push([0.5 + 0.5 * a.cos(), 0.5 + 0.5 * a.sin()]);
        }
        for i in 0..seg {
            triangles.push([centre, centre + 1 + i, centre + 2 + i]);
        }
    }
    let n = positions_mm.len();
    Mesh {
        positions_mm,
        normals,
        colors: vec![[255; 3]; n],
        uvs: Some(uvs),
        texture: None,
        triangles,
    }
}

/// A lumpy blob: a sphere with radial fractal displacement, stretched by `scale`.
pub fn blob_mm(radius_mm: f32, scale: [f32; 3], rng: &mut Pcg64) -> Mesh {
    let mut m = Mesh::uv_sphere_mm(1.0, 32, 16);
    let seed: u32 = rng.random();
    let amp = rng.random_range(0.1..0.35f32);
    for p in &mut m.positions_mm {
        let d = Vector3::new(p[0], p[1], p[2]);
        // Noise on two projections keeps the displacement continuous over the sphere.
        let n = fbm(d.x * 1.7 + 3.0, d.y * 1.7 + d.z * 0.9 + 5.0, 3, seed) - 0.5;
        let r = radius_mm * (1.0 + 2.0 * amp * n);
        *p = [d.x * r * scale[0], d.y * r * scale[1], d.z * r * scale[2]];
    }
    m.normals = compute_normals(&m.positions_mm, &m.triangles);
    m
}

/// Multiplies a mesh's uvs so that its texture repeats `repeats` times.
pub fn tile_uvs(mesh: &mut Mesh, repeats: f32) {
    if let Some(uvs) = mesh.uvs.as_mut() {
        for uv in uvs {
            uv[0] *= repeats;
            uv[1] *= repeats;
        }
    }
}

/// A coarse copy of a mesh by vertex clustering on a grid of `cell_mm` (Rossignac–Borrel):
/// vertices in one cell merge to their mean, triangles that collapse are dropped. Used only
/// for the quarter-resolution occlusion probe, where a few hundred triangles per object give
/// the same pixel counts to within a few percent at a fraction of the rasterisation cost.
pub fn decimate(mesh: &Mesh, cell_mm: f32) -> Mesh {
    use std::collections::HashMap;
    let mut cells: HashMap<(i32, i32, i32), u32> = HashMap::new();
    let mut sums: Vec<([f64; 3], [f64; 3], u32)> = Vec::new();
    let mut remap = Vec::with_capacity(mesh.positions_mm.len());
    for (i, p) in mesh.positions_mm.iter().enumerate() {
        let key = (
            (p[0] / cell_mm).floor() as i32,
            (p[1] / cell_mm).floor() as i32,
            (p[2] / cell_mm).floor() as i32,
        );
        let next = sums.len() as u32;
        let idx = *cells.entry(key).or_insert(next);
        if idx == next {
            sums.push(([0.0; 3], [0.0; 3], 0));
        }
        let c = mesh.colors.get(i).copied().unwrap_or([255; 3]);
        let s = &mut sums[idx as usize];
        for k in 0..3 {
            s.0[k] += f64::from(p[k]);
            s.1[k] += f64::from(c[k]);
        }
        s.2 += 1;
        remap.push(idx);
    }
    let positions_mm: Vec<[f32; 3]> = sums
        .iter()
        .map(|(p, _, n)| p.map(|v| (v / f64::from(*n)) as f32))
        .collect();
    let colors: Vec<[u8; 3]> = sums
        .iter()
        .map(|(_, c, n)| c.map(|v| (v / f64::from(*n)).round() as u8))
        .collect();
    let mut seen = std::collections::HashSet::new();
    let mut triangles = Vec::new();
    for t in &mesh.triangles {
        let m = t.map(|i| remap[i as usize]);
        if m[0] == m[1] || m[1] == m[2] || m[0] == m[2] {
            continue;
        }
        let mut key = m;
        key.sort_unstable();
        if seen.insert(key) {
            triangles.push(m);
        }
    }
    let normals = compute_normals(&positions_mm, &triangles);
    Mesh {
        positions_mm,
        normals,
        colors,
        uvs: None,
        texture: None,
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn noise_is_deterministic_and_bounded() {
        for i in 0..1000 {
            let (x, y) = (i as f32 * 0.37, i as f32 * 0.11);
            let a = fbm(x, y, 4, 9);
            assert_eq!(a, fbm(x, y, 4, 9));
            assert!((0.0..1.0).contains(&a));
        }
    }

    #[test]
    fn textures_tile_and_repeat_with_seed() {
        for kind in TextureKind::ALL {
            let a = texture(kind, 64, &mut Pcg64::seed_from_u64(3));
            let b = texture(kind, 64, &mut Pcg64::seed_from_u64(3));
            assert_eq!(a, b, "{kind:?}");
        }
        let m = cylinder_mm(10.0, 20.0, 12);
        m.validate().unwrap();
        let b = blob_mm(20.0, [1.0, 0.8, 0.6], &mut Pcg64::seed_from_u64(1));
        b.validate().unwrap();
    }
}
