//! The meshes a run draws from, uploaded once to both renderers: the target models, tables
//! and procedural clutter (shared by every scene, drawn from the seed alone).

use std::collections::BTreeMap;
use std::path::PathBuf;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use super::procedural::TextureKind;
use super::{mix, procedural, SynthConfig, SynthError};
use crate::bop::{self};
use crate::mesh::Mesh;
use crate::render::{MeshHandle, Renderer};

/// A mesh uploaded to both renderers, with what placement needs.
pub(super) struct Asset {
    pub(super) main: MeshHandle,
    pub(super) probe: MeshHandle,
    pub(super) vertices: Vec<Vector3<f64>>,
    pub(super) corners: [Vector3<f64>; 8],
}

pub(super) struct TargetModel {
    pub(super) obj_id: u32,
    pub(super) asset: Asset,
}

pub(super) struct Assets {
    /// A one-triangle mesh for culled items (main, probe).
    pub(super) placeholder: (MeshHandle, MeshHandle),
    pub(super) targets: Vec<TargetModel>,
    pub(super) tables: Vec<Asset>,
    pub(super) clutter: Vec<Asset>,
}

pub(super) fn upload(
    main: &mut Renderer,
    probe: &mut Renderer,
    mesh: &Mesh,
) -> Result<Asset, SynthError> {
    let all = mesh.vertices_mm();
    let step = (all.len() / 600).max(1);
    let vertices = all.iter().step_by(step).copied().collect();
    let bb = mesh.bounding_box_mm();
    let coarse = if mesh.triangles.len() > 600 {
        let size = bb.size_mm();
        let cell = (size.x.max(size.y).max(size.z) / 12.0) as f32;
        procedural::decimate(mesh, cell.max(1.0))
    } else {
        mesh.clone()
    };
    Ok(Asset {
        main: main.add_mesh(mesh)?,
        probe: probe.add_mesh(&coarse)?,
        vertices,
        corners: bb.corners_mm(),
    })
}

pub(super) fn build_assets(
    cfg: &SynthConfig,
    main: &mut Renderer,
    probe: &mut Renderer,
) -> Result<(Assets, BTreeMap<u32, bop::ModelInfo>), SynthError> {
    let info = bop::read_models_info(&cfg.models_dir.join("models_info.json"))?;
    if info.is_empty() {
        return Err(SynthError::Config {
            field: "--models",
            reason: format!("{} lists no objects", cfg.models_dir.display()),
        });
    }
    let mut targets = Vec::new();
    for &obj_id in info.keys() {
        let path = cfg.models_dir.join(format!("obj_{obj_id:06}.ply"));
        let mesh = Mesh::load_ply(&path).map_err(|source| SynthError::Mesh {
            path: path.clone(),
            source: Box::new(source),
        })?;
        targets.push(TargetModel {
            obj_id,
            asset: upload(main, probe, &mesh)?,
        });
    }

    let mut rng = Pcg64::seed_from_u64(mix(cfg.seed ^ 0xa55e_7500));
    let mut tables = Vec::new();
    for i in 0..10 {
        let kind = TextureKind::ALL[i % TextureKind::ALL.len()];
        let side = rng.random_range(1300.0..2600.0f32);
        let mut m = Mesh::rectangle_mm(side, side, 4);
        let tile_mm = match kind {
            TextureKind::Wood => rng.random_range(500.0..900.0),
            TextureKind::Cloth => rng.random_range(150.0..300.0),
            TextureKind::Tile => rng.random_range(300.0..700.0),
            _ => rng.random_range(300.0..800.0),
        };
        procedural::tile_uvs(&mut m, side / tile_mm);
        m.texture = Some(procedural::texture(kind, 512, &mut rng));
        tables.push(upload(main, probe, &m)?);
    }
    let mut clutter = Vec::new();
    for i in 0..48 {
        let mut m = match i % 3 {
            0 => {
                let tall = rng.random_bool(0.35);
                let h = if tall {
                    rng.random_range(150.0..300.0)
                } else {
                    rng.random_range(30.0..120.0)
                };
                Mesh::cuboid_mm([
                    rng.random_range(30.0..200.0),
                    rng.random_range(25.0..140.0),
                    h,
                ])
            }
            1 => procedural::cylinder_mm(
                rng.random_range(15.0..60.0),
                rng.random_range(40.0..280.0),
                24,
            ),
            _ => {
                let r = rng.random_range(25.0..70.0);
                let s = [
                    rng.random_range(0.7..1.4),
                    rng.random_range(0.7..1.4),
                    rng.random_range(0.5..1.2),
                ];
                procedural::blob_mm(r, s, &mut rng)
            }
        };
        if rng.random_bool(0.65) {
            let kind = TextureKind::ALL[rng.random_range(0..TextureKind::ALL.len())];
            m.texture = Some(procedural::texture(kind, 128, &mut rng));
            if m.uvs.is_none() {
                let uv = m
                    .positions_mm
                    .iter()
                    .map(|p| [p[0] / 60.0, p[1] / 60.0 + p[2] / 90.0])
                    .collect();
                m.uvs = Some(uv);
            }
        } else {
            let c = [rng.random(), rng.random(), rng.random()];
            m.colors = vec![c; m.positions_mm.len()];
            m.texture = None;
        }
        clutter.push(upload(main, probe, &m)?);
    }
    let tiny = Mesh::from_triangles(
        vec![[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0]],
        vec![[0, 1, 2]],
    )
    .map_err(|source| SynthError::Mesh {
        path: PathBuf::from("(placeholder)"),
        source: Box::new(source),
    })?;
    let placeholder = (main.add_mesh(&tiny)?, probe.add_mesh(&tiny)?);
    Ok((
        Assets {
            placeholder,
            targets,
            tables,
            clutter,
        },
        info,
    ))
}
