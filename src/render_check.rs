//! Meta Pose-Full's render and mask consistency of one detection (paper §3.3): the object is
//! rendered alone at the estimated pose into an image of the input's size and intrinsics, the
//! keypoint network runs on the render with the image's crop, and the network's visible mask of
//! the image crop is compared with the rendered silhouette over the crop window.
//!
//! Features `render` and `onnx`. Meshes are BOP `models/obj_<id:06>.ply` files (mm).

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use crate::camera::Intrinsics;
use crate::features::RenderCheck;
use crate::geometry::Pose;
use crate::keypoints::{CropRequest, CropWindow, KeypointModel, ModelCard, NetworkError, RgbView};
use crate::mask::{consistency, LabelImage, Mask, MaskConsistency, MaskSource, COVERAGE_DELTA_PX};
use crate::mesh::Mesh;
use crate::render::{Instance, Light, MeshHandle, RenderError, Renderer, View};

/// Why a render check could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RenderCheckError {
    /// A mesh file could not be read.
    #[error("mesh {path}: {message}")]
    Mesh {
        /// The file.
        path: String,
        /// What failed.
        message: String,
    },
    /// The renderer failed.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// The network failed on the render.
    #[error(transparent)]
    Network(#[from] NetworkError),
    /// No mesh for this object.
    #[error("no mesh for object {obj_id}")]
    NoMesh {
        /// BOP object id.
        obj_id: u32,
    },
}

/// What one check needs.
#[derive(Debug, Clone, Copy)]
pub struct CheckInput<'a> {
    /// Intrinsics of the (undistorted) image, px.
    pub intrinsics: &'a Intrinsics,
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// The detection's crop request (object index, box), as run on the image.
    pub request: CropRequest,
    /// BOP id of the object.
    pub obj_id: u32,
    /// The estimated pose, model → camera, mm.
    pub pose: &'a Pose,
    /// The observed visible mask.
    pub observed: Observed<'a>,
    /// The image crop's window.
    pub window: CropWindow,
}

/// Where the observed visible mask of a detection comes from.
#[derive(Debug, Clone, Copy)]
pub enum Observed<'a> {
    /// The network's mask-head probabilities of the image crop (M×M, row-major).
    Grid(&'a [f32]),
    /// An external segmenter's label image and this detection's label.
    Labels(&'a LabelImage, u16),
}

/// Stage times of one check, µs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CheckTimings {
    /// Rendering and readback.
    pub render_us: f64,
    /// The network on the render (crop + inference + decode).
    pub network_us: f64,
    /// Mask upsampling, boundaries and distances.
    pub mask_us: f64,
}

/// A renderer with the card's object meshes, reused across detections.
pub struct RenderChecker {
    renderer: Renderer,
    meshes: HashMap<u32, MeshHandle>,
}

impl std::fmt::Debug for RenderChecker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RenderChecker")
            .field("adapter", &self.renderer.adapter_info())
            .field("meshes", &self.meshes.len())
            .finish()
    }
}

/// Threshold on the mask probability.
const MASK_THRESHOLD: f32 = 0.5;

impl RenderChecker {
    /// Loads `models_dir/obj_<id:06>.ply` for every object of the card and makes a renderer
    /// (its targets start at 640 × 480 and follow each check's image size).
    ///
    /// # Errors
    /// [`RenderCheckError::Mesh`] for a missing or malformed mesh, [`RenderCheckError::Render`]
    /// when no renderer can be made (install lavapipe: `launch-free-scripts/env-render.sh`).
    pub fn new(models_dir: &Path, card: &ModelCard) -> Result<Self, RenderCheckError> {
        let mut renderer = Renderer::new(640, 480)?;
        let mut meshes = HashMap::new();
        for o in &card.objects {
            let path = models_dir.join(format!("obj_{:06}.ply", o.id));
            let mesh = Mesh::load_ply(&path).map_err(|e| RenderCheckError::Mesh {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
            meshes.insert(o.id, renderer.add_mesh(&mesh)?);
        }
        Ok(Self { renderer, meshes })
    }

    /// Renders the object at the pose, runs the network on the render with the same crop, and
    /// compares the masks.
    ///
    /// # Errors
    /// [`RenderCheckError`] when the object has no mesh, or rendering or the network fails.
    pub fn check(
        &mut self,
        network: &mut dyn KeypointModel,
        input: &CheckInput<'_>,
    ) -> Result<(RenderCheck, CheckTimings), RenderCheckError> {
        let mesh = *self
            .meshes
            .get(&input.obj_id)
            .ok_or(RenderCheckError::NoMesh {
                obj_id: input.obj_id,
            })?;
        let t0 = Instant::now();
        let instances = [Instance {
            mesh,
            pose: *input.pose,
            id: 1,
        }];
        let out = self.renderer.render(&View {
            intrinsics: *input.intrinsics,
            width: input.width as u32,
            height: input.height as u32,
            instances: &instances,
            light: Light::default(),
            near_mm: 1.0,
            far_mm: 100_000.0,
            background_rgb: [0, 0, 0],
            silhouette_margin_px: 0,
        })?;
        let t1 = Instant::now();
        let pred = network
            .predict(
                &RgbView {
                    width: input.width,
                    height: input.height,
                    stride: 3 * input.width,
                    data: out.color.as_raw(),
                },
                &[input.request],
            )?
            .remove(0);
        let t2 = Instant::now();
        let (observed, source) = match input.observed {
            Observed::Grid(grid) => (
                observed_mask(grid, &input.window, input.width, input.height),
                MaskSource::Head,
            ),
            Observed::Labels(labels, value) => {
                let w = window_pixels(&input.window, input.width, input.height);
                (
                    labels.mask(value, w.x0, w.y0, w.width, w.height),
                    MaskSource::Segmenter,
                )
            }
        };
        let mut rendered = Mask::empty(observed.x0, observed.y0, observed.width, observed.height);
        for row in 0..observed.height {
            for col in 0..observed.width {
                let (u, v) = (observed.x0 as usize + col, observed.y0 as usize + row);
                rendered.data[row * observed.width + col] = out.ids[v * input.width + u] == 1;
            }
        }
        let mask = MaskConsistency {
            source,
            ..consistency(&observed, &rendered, COVERAGE_DELTA_PX)
        };
        let t3 = Instant::now();
        let check = RenderCheck {
            keypoints: pred
                .keypoints_px
                .iter()
                .zip(&pred.confidences)
                .map(|(p, s)| [p.x, p.y, *s])
                .collect(),
            mask,
        };
        let us = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e6;
        Ok((
            check,
            CheckTimings {
                render_us: us(t0, t1),
                network_us: us(t1, t2),
                mask_us: us(t2, t3),
            },
        ))
    }
}

/// An empty mask over the image pixels whose centres lie in the crop window (clipped to the
/// image).
fn window_pixels(window: &CropWindow, width: usize, height: usize) -> Mask {
    let o = window.origin_px;
    let s = window.side_px;
    let u0 = (o.x.ceil().max(0.0) as i64).min(width as i64);
    let v0 = (o.y.ceil().max(0.0) as i64).min(height as i64);
    let u1 = ((o.x + s).floor() as i64).min(width as i64 - 1);
    let v1 = ((o.y + s).floor() as i64).min(height as i64 - 1);
    let (w, h) = ((u1 - u0 + 1).max(0) as usize, (v1 - v0 + 1).max(0) as usize);
    Mask::empty(u0, v0, w, h)
}

/// The image pixels whose centres lie in the crop window (clipped to the image), as a mask:
/// each pixel's probability is the bilinear interpolation of the M×M grid at its heatmap
/// coordinate (`h = (p − o)·M/S − 0.5`, clamped to the grid), thresholded at 0.5.
pub fn observed_mask(grid: &[f32], window: &CropWindow, width: usize, height: usize) -> Mask {
    let m = (grid.len() as f64).sqrt().round() as usize;
    let o = window.origin_px;
    let s = window.side_px;
    let mut mask = window_pixels(window, width, height);
    let (u0, v0, w, h) = (mask.x0, mask.y0, mask.width, mask.height);
    if m == 0 {
        return mask;
    }
    let sample = |x: f64, y: f64| -> f32 {
        let x = x.clamp(0.0, (m - 1) as f64);
        let y = y.clamp(0.0, (m - 1) as f64);
        let (i0, j0) = (x.floor() as usize, y.floor() as usize);
        let (i1, j1) = ((i0 + 1).min(m - 1), (j0 + 1).min(m - 1));
        let (fx, fy) = ((x - i0 as f64) as f32, (y - j0 as f64) as f32);
        let at = |i: usize, j: usize| grid[j * m + i];
        (1.0 - fy) * ((1.0 - fx) * at(i0, j0) + fx * at(i1, j0))
            + fy * ((1.0 - fx) * at(i0, j1) + fx * at(i1, j1))
    };
    let scale = m as f64 / s;
    for row in 0..h {
        let hy = ((v0 + row as i64) as f64 - o.y) * scale - 0.5;
        for col in 0..w {
            let hx = ((u0 + col as i64) as f64 - o.x) * scale - 0.5;
            mask.data[row * w + col] = sample(hx, hy) > MASK_THRESHOLD;
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point2;

    #[test]
    fn observed_mask_maps_cells_to_image_pixels() {
        // A 4×4 grid over a 40 px window at (100, 50): cell (i, j) covers image
        // [100 + 10i, 110 + 10i) × [50 + 10j, 60 + 10j). Mark cell (1, 2) only.
        let mut grid = vec![0.0f32; 16];
        grid[2 * 4 + 1] = 1.0;
        let window = CropWindow {
            origin_px: Point2::new(99.5, 49.5),
            side_px: 40.0,
        };
        let m = observed_mask(&grid, &window, 640, 480);
        assert_eq!((m.x0, m.y0, m.width, m.height), (100, 50, 40, 40));
        // Bilinear from the cell centre (u = 114.5, v = 74.5) falls to 0.5 half a cell away:
        // the pixels strictly within ±5 px of the centre are set.
        assert!(m.at(14, 24) && m.at(15, 25));
        assert!(!m.at(14, 14) && !m.at(30, 24));
        let set: Vec<(usize, usize)> = (0..40)
            .flat_map(|r| (0..40).map(move |c| (c, r)))
            .filter(|&(c, r)| m.at(c as i64, r as i64))
            .collect();
        let (cmin, cmax) = (
            set.iter().map(|p| p.0).min().unwrap(),
            set.iter().map(|p| p.0).max().unwrap(),
        );
        let (rmin, rmax) = (
            set.iter().map(|p| p.1).min().unwrap(),
            set.iter().map(|p| p.1).max().unwrap(),
        );
        assert_eq!((cmin, cmax, rmin, rmax), (10, 19, 20, 29));
    }

    #[test]
    fn observed_mask_is_clipped_to_the_image() {
        let grid = vec![1.0f32; 16];
        let window = CropWindow {
            origin_px: Point2::new(-20.5, 460.0),
            side_px: 40.0,
        };
        let m = observed_mask(&grid, &window, 640, 480);
        assert_eq!((m.x0, m.y0), (0, 460));
        assert_eq!((m.width, m.height), (20, 20));
        assert_eq!(m.area(), 400);
    }
}
