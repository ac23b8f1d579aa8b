//! View probing: the occlusion a candidate camera would give, estimated at quarter
//! resolution from ids and unoccluded silhouettes.

use super::assets::Assets;
use super::histogram::Histogram;
use super::setup::{instances, SceneSetup};
use super::truth::ImageRect;
use super::{SynthError, FAR_MM, NEAR_MM, PROBE_H, PROBE_OX, PROBE_OY, PROBE_SCALE, PROBE_W};
use crate::camera::Intrinsics;
use crate::geometry::Pose;
use crate::render::{Renderer, View};

pub(super) fn probe_intrinsics(k: &Intrinsics) -> Intrinsics {
    // Pixel centres: full-res u ↦ (u + 0.5)·s − 0.5, then the margin offset.
    Intrinsics {
        fx: k.fx * PROBE_SCALE,
        fy: k.fy * PROBE_SCALE,
        cx: (k.cx + 0.5) * PROBE_SCALE - 0.5 + f64::from(PROBE_OX),
        cy: (k.cy + 0.5) * PROBE_SCALE - 0.5 + f64::from(PROBE_OY),
        skew: 0.0,
    }
}

/// Estimated occlusion of every target in view for one camera, from the probe renderer.
pub(super) fn probe_view(
    probe: &mut Renderer,
    s: &SceneSetup,
    assets: &Assets,
    cam_from_world: &Pose,
    light: crate::render::Light,
) -> Result<Histogram, SynthError> {
    let inst = instances(s, assets, cam_from_world, true, None);
    let view = View {
        intrinsics: probe_intrinsics(&s.intrinsics),
        width: PROBE_W,
        height: PROBE_H,
        instances: &inst,
        light,
        near_mm: NEAR_MM,
        far_mm: FAR_MM,
        background_rgb: [0, 0, 0],
        silhouette_margin_px: 0,
    };
    let (out, sils) = probe.render_with_silhouettes(&view)?;
    let (x0, y0, x1, y1) = (PROBE_OX, PROBE_OY, PROBE_W - PROBE_OX, PROBE_H - PROBE_OY);
    let mut h = Histogram::default();
    for sil in &sils {
        let all = sil.pixel_count();
        if all == 0 {
            continue;
        }
        let (mut inside, mut vis) = (0usize, 0usize);
        let r = ImageRect::of(sil.rect);
        for v in r.y.max(y0)..(r.y + r.height).min(y1) {
            for u in r.x.max(x0)..(r.x + r.width).min(x1) {
                if sil.depth_at(i64::from(u), i64::from(v)) > 0.0 {
                    inside += 1;
                    if out.ids[out.index(u, v)] == sil.id {
                        vis += 1;
                    }
                }
            }
        }
        if inside > 0 {
            h.add(1.0 - vis as f64 / all as f64);
        }
    }
    Ok(h)
}
