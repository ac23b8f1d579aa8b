//! One image at full resolution and its ground truth, as bop_toolkit's `calc_gt_info.py`
//! defines it (see the module docs of [`super`]).

use image::{GrayImage, RgbImage};

use super::assets::Assets;
use super::setup::{instances, Kind, SceneSetup};
use super::{SynthError, DEPTH_SCALE, FAR_MM, HEIGHT, NEAR_MM, WIDTH};
use crate::bop::{self, GtInfo};
use crate::camera::Intrinsics;
use crate::geometry::Pose;
use crate::render::{Renderer, Silhouette, View};

/// One instance's ground truth for an image.
pub(super) struct InstanceGt {
    pub(super) obj_id: u32,
    pub(super) pose: Pose,
    pub(super) mask: GrayImage,
    pub(super) mask_visib: GrayImage,
    pub(super) info: GtInfo,
    pub(super) truncated: bool,
}

/// Pixel extents accumulator (inclusive).
#[derive(Clone, Copy)]
pub(super) struct Extent {
    pub(super) min: (i64, i64),
    pub(super) max: (i64, i64),
    pub(super) count: u64,
}

impl Extent {
    pub(super) fn new() -> Self {
        Self {
            min: (i64::MAX, i64::MAX),
            max: (i64::MIN, i64::MIN),
            count: 0,
        }
    }
    pub(super) fn add(&mut self, u: i64, v: i64) {
        self.min = (self.min.0.min(u), self.min.1.min(v));
        self.max = (self.max.0.max(u), self.max.1.max(v));
        self.count += 1;
    }
    /// bop_toolkit's `calc_2d_bbox`: [x_min, y_min, x_max − x_min, y_max − y_min].
    pub(super) fn bbox(&self) -> [i64; 4] {
        [
            self.min.0,
            self.min.1,
            self.max.0 - self.min.0,
            self.max.1 - self.min.1,
        ]
    }
}

/// Renders one image at full resolution and derives its GT.
#[allow(clippy::type_complexity)]
pub(super) fn render_image(
    main: &mut Renderer,
    s: &SceneSetup,
    assets: &Assets,
    cam_from_world: &Pose,
    light: crate::render::Light,
) -> Result<(RgbImage, Vec<f32>, Vec<u16>, Vec<InstanceGt>), SynthError> {
    let inst = instances(
        s,
        assets,
        cam_from_world,
        false,
        Some((&s.intrinsics, WIDTH, HEIGHT)),
    );
    let view = View {
        intrinsics: s.intrinsics,
        width: WIDTH,
        height: HEIGHT,
        instances: &inst,
        light,
        near_mm: NEAR_MM,
        far_mm: FAR_MM,
        background_rgb: [0, 0, 0],
        silhouette_margin_px: 0,
    };
    let (out, sils) = main.render_with_silhouettes(&view)?;
    let depth_u16 = bop::depth_mm_to_u16(&out.depth_mm, DEPTH_SCALE);

    let mut work = silhouette_extents(&sils);
    add_outside_extents(main, s, assets, &inst, &view, &mut work)?;
    let gts = ground_truth(s, assets, &inst, &out, &depth_u16, &work);
    Ok((out.color, out.depth_mm, depth_u16, gts))
}

/// One silhouette's pixel extent, the part outside the image included once counted.
struct Work<'a> {
    sil: &'a Silhouette,
    extent: Extent,
    truncated: bool,
}

/// The extent of every non-empty silhouette inside the image, and whether it touches the
/// border (then its outside part is rendered too).
fn silhouette_extents(sils: &[Silhouette]) -> Vec<Work<'_>> {
    let (w, h) = (WIDTH, HEIGHT);
    let mut work: Vec<Work> = Vec::new();
    for sil in sils {
        if sil.pixel_count() == 0 {
            continue;
        }
        let r = ImageRect::of(sil.rect);
        let truncated = r.x == 0 || r.y == 0 || r.x + r.width >= w || r.y + r.height >= h;
        let mut extent = Extent::new();
        for v in r.y..r.y + r.height {
            for u in r.x..r.x + r.width {
                if sil.depth_at(i64::from(u), i64::from(v)) > 0.0 {
                    extent.add(i64::from(u), i64::from(v));
                }
            }
        }
        work.push(Work {
            sil,
            extent,
            truncated,
        });
    }
    work
}

/// Adds to each truncated silhouette's extent its part outside the image: the 8 neighbouring
/// tiles of a 3 × 3 canvas, each rendered with the principal point shifted (as bop_toolkit's
/// 3× canvas).
fn add_outside_extents(
    main: &mut Renderer,
    s: &SceneSetup,
    assets: &Assets,
    inst: &[crate::render::Instance],
    view: &View,
    work: &mut [Work<'_>],
) -> Result<(), SynthError> {
    let (w, h) = (WIDTH, HEIGHT);
    let trunc: Vec<usize> = (0..work.len()).filter(|&i| work[i].truncated).collect();
    if !trunc.is_empty() {
        for ty in -1i64..=1 {
            for tx in -1i64..=1 {
                if tx == 0 && ty == 0 {
                    continue;
                }
                let (u0, v0) = (tx * i64::from(w), ty * i64::from(h));
                let mut tile_inst = Vec::new();
                let mut owners = Vec::new();
                for &i in &trunc {
                    let instance = &inst[work[i].sil.instance];
                    let a = match s.items[work[i].sil.instance].kind {
                        Kind::Target(t) => &assets.targets[t].asset,
                        _ => continue,
                    };
                    // Projected box of the model's bounding box: does it reach this tile?
                    let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
                    let mut behind = false;
                    for c in &a.corners {
                        let p = instance.pose.transform(c);
                        match s
                            .intrinsics
                            .project(&p)
                            .filter(|_| p.z > f64::from(NEAR_MM))
                        {
                            Some(px) => {
                                lo = (lo.0.min(px.x), lo.1.min(px.y));
                                hi = (hi.0.max(px.x), hi.1.max(px.y));
                            }
                            None => behind = true,
                        }
                    }
                    let reaches = behind
                        || (hi.0 >= u0 as f64 - 1.0
                            && lo.0 <= (u0 + i64::from(w)) as f64
                            && hi.1 >= v0 as f64 - 1.0
                            && lo.1 <= (v0 + i64::from(h)) as f64);
                    if reaches {
                        tile_inst.push(*instance);
                        owners.push(i);
                    }
                }
                if tile_inst.is_empty() {
                    continue;
                }
                let k = Intrinsics {
                    cx: s.intrinsics.cx - u0 as f64,
                    cy: s.intrinsics.cy - v0 as f64,
                    ..s.intrinsics
                };
                let tview = View {
                    intrinsics: k,
                    instances: &tile_inst,
                    ..*view
                };
                let tsils = main.render_silhouettes(&tview)?;
                for ts in &tsils {
                    let owner = owners[ts.instance];
                    let r = ImageRect::of(ts.rect);
                    for v in r.y..r.y + r.height {
                        for u in r.x..r.x + r.width {
                            if ts.depth_at(i64::from(u), i64::from(v)) > 0.0 {
                                work[owner].extent.add(i64::from(u) + u0, i64::from(v) + v0);
                            }
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

/// Each target's masks and GT info from its silhouette, the frame's ids and depth.
fn ground_truth(
    s: &SceneSetup,
    assets: &Assets,
    inst: &[crate::render::Instance],
    out: &crate::render::RenderOutput,
    depth_u16: &[u16],
    work: &[Work<'_>],
) -> Vec<InstanceGt> {
    let (w, h) = (WIDTH, HEIGHT);
    let mut gts = Vec::with_capacity(work.len());
    for wk in work {
        let sil = wk.sil;
        let Kind::Target(t) = s.items[sil.instance].kind else {
            continue;
        };
        let mut mask = GrayImage::new(w, h);
        let mut mask_visib = GrayImage::new(w, h);
        let mut vis_extent = Extent::new();
        let (mut in_image, mut valid) = (0u64, 0u64);
        let r = ImageRect::of(sil.rect);
        for v in r.y..r.y + r.height {
            for u in r.x..r.x + r.width {
                if sil.depth_at(i64::from(u), i64::from(v)) <= 0.0 {
                    continue;
                }
                in_image += 1;
                mask.put_pixel(u, v, image::Luma([255]));
                let i = out.index(u, v);
                if depth_u16[i] > 0 {
                    valid += 1;
                }
                if out.ids[i] == sil.id {
                    mask_visib.put_pixel(u, v, image::Luma([255]));
                    vis_extent.add(i64::from(u), i64::from(v));
                }
            }
        }
        let all = wk.extent.count.max(in_image);
        let visib = vis_extent.count;
        let none = [-1, -1, -1, -1];
        let info = GtInfo {
            bbox_obj: if visib > 0 { wk.extent.bbox() } else { none },
            bbox_visib: if visib > 0 { vis_extent.bbox() } else { none },
            px_count_all: all,
            px_count_valid: valid,
            px_count_visib: visib,
            visib_fract: if all > 0 {
                visib as f64 / all as f64
            } else {
                0.0
            },
        };
        gts.push(InstanceGt {
            obj_id: assets.targets[t].obj_id,
            pose: inst[sil.instance].pose,
            mask,
            mask_visib,
            info,
            truncated: all > in_image,
        });
    }
    gts
}

/// A silhouette rectangle inside the image (the renderer's silhouettes are clipped to the image
/// when `silhouette_margin_px` is 0, as synth renders them), in unsigned pixel coordinates.
#[derive(Debug, Clone, Copy)]
pub(super) struct ImageRect {
    pub(super) x: u32,
    pub(super) y: u32,
    pub(super) width: u32,
    pub(super) height: u32,
}

impl ImageRect {
    pub(super) fn of(r: crate::render::PixelRect) -> Self {
        let (x, y) = (r.x.max(0), r.y.max(0));
        Self {
            x: x as u32,
            y: y as u32,
            width: (i64::from(r.width) - i64::from(x - r.x)).max(0) as u32,
            height: (i64::from(r.height) - i64::from(y - r.y)).max(0) as u32,
        }
    }
}
