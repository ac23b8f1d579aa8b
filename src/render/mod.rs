//! Off-screen wgpu renderer: colour, depth in mm and an instance-id mask through an exact
//! pinhole camera from K.
//!
//! One [`Renderer`] is made once and reused for every frame: pipelines, samplers and bind-group
//! layouts are created in [`Renderer::new`]; meshes are uploaded once by
//! [`Renderer::add_mesh`]; render targets and readback buffers are re-created only when the
//! image size grows or changes. Each call to [`Renderer::render`],
//! [`Renderer::render_silhouettes`] or [`Renderer::render_with_silhouettes`] is one queue
//! submission and one blocking readback.
//!
//! Conventions: poses map model → camera (`x_cam = R·x_model + t`, mm), camera frame OpenCV
//! (x right, y down, z forward), pixels OpenCV / BOP (centre of the top-left pixel at (0, 0)),
//! images row-major from the top-left. Depth is the camera-frame z (along the optical axis,
//! **not** the distance along the ray) in mm, 0 where no surface was hit. See
//! [`projection`] for the clip-space mapping.
//!
//! Shading: `albedo · (ambient + diffuse · max(0, n·l)) · light colour`, albedo = vertex colour ×
//! texture, two-sided (the normal is turned towards the camera; no backface culling, because
//! BOP meshes are not always consistently wound). No shadows.
//!
//! Adapter choice: any real GPU first (discrete, integrated, virtual), else a CPU rasteriser:
//! lavapipe (Vulkan) before llvmpipe (GL). On a machine without a GPU install lavapipe with
//! `launch-free-scripts/env-render.sh`; the Vulkan loader finds it in `/usr/share/vulkan/icd.d`
//! even when `VK_ICD_FILENAMES` is unset. `WGPU_BACKEND=vulkan|gl` restricts the backends.
//!
//! Inside: adapter and pipelines (`device`), mesh upload (`upload`), size-dependent targets
//! (`targets`), the silhouette atlas's windows and packing, pure and unit-tested (`atlas`), and
//! one frame's uniforms, passes and readback (`draw`).
//!
//! # Examples
//! ```no_run
//! use metapose::{camera::Intrinsics, geometry::Pose, mesh::Mesh};
//! use metapose::render::{Instance, Light, Renderer, View};
//! use nalgebra::{Matrix3, Vector3};
//!
//! let mut renderer = Renderer::new(640, 480)?;
//! let cube = renderer.add_mesh(&Mesh::cuboid_mm([50.0, 50.0, 50.0]))?;
//! let instances = [Instance {
//!     mesh: cube,
//!     pose: Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 500.0)),
//!     id: 1,
//! }];
//! let view = View {
//!     intrinsics: Intrinsics { fx: 572.4, fy: 573.6, cx: 325.3, cy: 242.0, skew: 0.0 },
//!     width: 640,
//!     height: 480,
//!     instances: &instances,
//!     light: Light::default(),
//!     near_mm: 10.0,
//!     far_mm: 5000.0,
//!     background_rgb: [0, 0, 0],
//!     silhouette_margin_px: 0,
//! };
//! // Colour + depth + ids (occluded) and each instance alone, in one submission.
//! let (frame, silhouettes) = renderer.render_with_silhouettes(&view)?;
//! let visible = frame.ids.iter().filter(|&&id| id == 1).count();
//! let visib_fract = visible as f64 / silhouettes[0].pixel_count_in_image(640, 480) as f64;
//! # let _ = visib_fract;
//! # Ok::<(), metapose::render::RenderError>(())
//! ```

mod atlas;
mod device;
mod draw;
pub mod projection;
mod targets;
mod upload;

use crate::camera::Intrinsics;
use crate::geometry::Pose;
use targets::{Atlas, FrameTargets};
use upload::GpuMesh;

/// The WGSL source of every pipeline (validated with naga in `tests/shader_validation.rs`).
pub const SHADER_WGSL: &str = include_str!("shader.wgsl");

/// Why the renderer could not be created or could not render.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// No graphics adapter at all (no GPU, no lavapipe, no llvmpipe).
    #[error(
        "no graphics adapter found ({details}); on a machine without a GPU install the CPU \
         Vulkan driver with `source launch-free-scripts/env-render.sh` (lavapipe)"
    )]
    NoAdapter {
        /// What wgpu reported.
        details: String,
    },
    /// The adapter refused to create a device.
    #[error("adapter {adapter} refused a device: {source}")]
    RequestDevice {
        /// The adapter's description.
        adapter: String,
        /// wgpu's error.
        source: wgpu::RequestDeviceError,
    },
    /// The image size is zero or larger than the adapter allows.
    #[error("image size {width}×{height} px is not supported (each side 1..={max})")]
    BadSize {
        /// Requested width, px.
        width: u32,
        /// Requested height, px.
        height: u32,
        /// The adapter's largest 2D texture side, px.
        max: u32,
    },
    /// near/far are not `0 < near < far`, finite.
    #[error("bad depth range: near {near_mm} mm, far {far_mm} mm (need 0 < near < far)")]
    BadDepthRange {
        /// Near plane, mm.
        near_mm: f32,
        /// Far plane, mm.
        far_mm: f32,
    },
    /// The intrinsics are unusable (non-finite, fx or fy ≤ 0).
    #[error("bad intrinsics: {0}")]
    BadIntrinsics(#[from] crate::camera::CameraError),
    /// A pose has a non-finite entry.
    #[error("instance {index} (id {id}) has a non-finite pose")]
    BadPose {
        /// Index into `View::instances`.
        index: usize,
        /// The instance's id.
        id: u16,
    },
    /// A [`MeshHandle`] that this renderer did not hand out.
    #[error("mesh handle {handle} is unknown to this renderer ({count} meshes uploaded)")]
    UnknownMesh {
        /// The handle's index.
        handle: usize,
        /// How many meshes this renderer holds.
        count: usize,
    },
    /// The mesh is inconsistent or too large for the GPU.
    #[error("cannot upload mesh: {message}")]
    BadMesh {
        /// What is wrong.
        message: String,
    },
    /// wgpu reported a validation or out-of-memory error.
    #[error("GPU error during {during}: {message}")]
    Gpu {
        /// What the renderer was doing.
        during: &'static str,
        /// wgpu's message.
        message: String,
    },
    /// Waiting for the GPU or mapping a readback buffer failed.
    #[error("GPU readback failed: {message}")]
    Readback {
        /// What failed.
        message: String,
    },
}

/// A mesh uploaded to one [`Renderer`] (meaningless to any other).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct MeshHandle(usize);

impl MeshHandle {
    /// The index of the mesh in upload order.
    pub fn index(&self) -> usize {
        self.0
    }
}

/// One object to draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Instance {
    /// The uploaded mesh.
    pub mesh: MeshHandle,
    /// Model → camera, mm (`x_cam = R·x_model + t`).
    pub pose: Pose,
    /// Written to the id mask; 0 = drawn (colour, depth) but unlabelled, like the background
    /// (use it for a table or for clutter without a mask). Silhouettes skip id 0.
    pub id: u16,
}

/// A directional light plus ambient term, camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Ambient factor (0..1 typical).
    pub ambient: f32,
    /// Diffuse (Lambertian) factor.
    pub diffuse: f32,
    /// Direction **towards** the light, camera frame (need not be unit length).
    pub direction_cam: [f32; 3],
    /// Light colour, linear factors per channel (1, 1, 1 = white).
    pub color: [f32; 3],
}

impl Default for Light {
    /// Ambient 0.4, diffuse 0.6, light at the camera (towards −z), white.
    fn default() -> Self {
        Light {
            ambient: 0.4,
            diffuse: 0.6,
            direction_cam: [0.0, 0.0, -1.0],
            color: [1.0, 1.0, 1.0],
        }
    }
}

/// What to render: a camera and the instances it sees.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// Pinhole intrinsics, px (OpenCV convention; skew honoured).
    pub intrinsics: Intrinsics,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// The objects; drawn in order, nearer surfaces win (z-test).
    pub instances: &'a [Instance],
    /// The light.
    pub light: Light,
    /// Near clipping plane, mm (camera z).
    pub near_mm: f32,
    /// Far clipping plane, mm (camera z).
    pub far_mm: f32,
    /// Colour of pixels where nothing is drawn.
    pub background_rgb: [u8; 3],
    /// Silhouettes are rendered over the image grown by this many pixels on every side, so
    /// that the part of an object outside the image is known too (BOP `bbox_obj` is the box of
    /// the whole projected object); 0 clips them to the image. No effect on the main render.
    pub silhouette_margin_px: u32,
}

/// A rendered frame. All images are `width × height`, row-major from the top-left pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Shaded colour (sRGB bytes as the albedo; `background_rgb` where nothing is drawn).
    pub color: image::RgbImage,
    /// Camera-frame z of the visible surface, mm; 0 where nothing is drawn.
    pub depth_mm: Vec<f32>,
    /// Id of the visible instance; 0 for background or id-0 instances.
    pub ids: Vec<u16>,
}

impl RenderOutput {
    /// Row-major index of pixel (u, v).
    pub fn index(&self, u: u32, v: u32) -> usize {
        v as usize * self.width as usize + u as usize
    }
}

/// Integer pixel rectangle `[x, x + width) × [y, y + height)` in full-image pixel
/// coordinates; `x`, `y` may be negative when a silhouette margin reaches past the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PixelRect {
    /// Left column, px.
    pub x: i32,
    /// Top row, px.
    pub y: i32,
    /// Width, px (0 = empty).
    pub width: u32,
    /// Height, px (0 = empty).
    pub height: u32,
}

impl PixelRect {
    /// True when the rectangle holds no pixel.
    pub fn is_empty(&self) -> bool {
        self.width == 0 || self.height == 0
    }

    /// True when pixel (u, v) lies inside.
    pub fn contains(&self, u: i64, v: i64) -> bool {
        u >= self.x as i64
            && v >= self.y as i64
            && u < self.x as i64 + self.width as i64
            && v < self.y as i64 + self.height as i64
    }
}

/// One instance rendered alone (unoccluded), cropped to a window that contains it.
///
/// `depth_mm` covers only `rect` (row-major, `rect.width × rect.height`): pixel (u, v) of the
/// full image is `depth_mm[(v − rect.y) · rect.width + (u − rect.x)]` when inside `rect`, and
/// has no surface when outside it. The mask is `depth_mm > 0`. `rect` is a conservative window
/// (the projected bounding box of the mesh plus a pixel, clipped to the image grown by
/// [`View::silhouette_margin_px`] on every side), not the tight bounding box of the mask; an
/// instance entirely outside that area, or behind the camera, has an empty `rect`.
#[derive(Debug, Clone, PartialEq)]
pub struct Silhouette {
    /// The instance's id.
    pub id: u16,
    /// Index of the instance in `View::instances`.
    pub instance: usize,
    /// The window of the full image covered by `depth_mm`.
    pub rect: PixelRect,
    /// Camera-frame z of the instance's surface, mm, 0 = no surface; `rect`-sized, row-major.
    pub depth_mm: Vec<f32>,
}

impl Silhouette {
    /// Depth at a full-image pixel (may be outside the image when a margin was asked for), mm;
    /// 0 outside the window or off the surface.
    pub fn depth_at(&self, u: i64, v: i64) -> f32 {
        let r = &self.rect;
        if !r.contains(u, v) {
            return 0.0;
        }
        self.depth_mm[((v - r.y as i64) * r.width as i64 + (u - r.x as i64)) as usize]
    }

    /// Pixels the instance covers inside the `width × height` image (BOP `px_count_all`).
    pub fn pixel_count_in_image(&self, width: u32, height: u32) -> usize {
        self.covered()
            .filter(|&(u, v)| u >= 0 && v >= 0 && u < width as i64 && v < height as i64)
            .count()
    }

    /// Pixels the instance covers, margin included.
    pub fn pixel_count(&self) -> usize {
        self.depth_mm.iter().filter(|&&d| d > 0.0).count()
    }

    /// Tight bounding box of the covered pixels, margin included (BOP `bbox_obj` when rendered
    /// with a margin), `None` when nothing is covered.
    pub fn mask_bbox(&self) -> Option<PixelRect> {
        let (mut x0, mut y0, mut x1, mut y1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
        for (u, v) in self.covered() {
            x0 = x0.min(u);
            y0 = y0.min(v);
            x1 = x1.max(u);
            y1 = y1.max(v);
        }
        (x0 <= x1).then(|| PixelRect {
            x: x0 as i32,
            y: y0 as i32,
            width: (x1 - x0 + 1) as u32,
            height: (y1 - y0 + 1) as u32,
        })
    }

    /// Full-image pixels (u, v) the instance covers, row by row.
    pub fn covered(&self) -> impl Iterator<Item = (i64, i64)> + '_ {
        let r = self.rect;
        self.depth_mm
            .iter()
            .enumerate()
            .filter(|(_, &d)| d > 0.0)
            .map(move |(i, _)| {
                (
                    r.x as i64 + (i % r.width as usize) as i64,
                    r.y as i64 + (i / r.width as usize) as i64,
                )
            })
    }

    /// The mask inside the `width × height` image, row-major, true where the instance covers
    /// a pixel (BOP `mask/`).
    pub fn full_mask(&self, width: u32, height: u32) -> Vec<bool> {
        let mut m = vec![false; width as usize * height as usize];
        for (u, v) in self.covered() {
            if u >= 0 && v >= 0 && u < width as i64 && v < height as i64 {
                m[v as usize * width as usize + u as usize] = true;
            }
        }
        m
    }
}

/// Off-screen renderer; see the module docs.
pub struct Renderer {
    _instance: wgpu::Instance,
    info: wgpu::AdapterInfo,
    device: wgpu::Device,
    queue: wgpu::Queue,
    main_pipeline: wgpu::RenderPipeline,
    depth_pipeline: wgpu::RenderPipeline,
    uniform_layout: wgpu::BindGroupLayout,
    texture_layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    uniform_stride: u64,
    uniform_capacity: u64,
    uniform_buf: wgpu::Buffer,
    uniform_bg: wgpu::BindGroup,
    meshes: Vec<GpuMesh>,
    max_side: u32,
    frame: Option<FrameTargets>,
    atlas: Option<Atlas>,
    sil_readback: Option<(wgpu::Buffer, u64)>,
    uniform_scratch: Vec<u8>,
}

impl Renderer {
    /// The adapter in use: name, backend, type and driver (e.g. `llvmpipe (LLVM 15.0.6, 256
    /// bits) (Vulkan, Cpu, driver llvmpipe Mesa 22.3.6 …)`).
    pub fn adapter_info(&self) -> String {
        device::describe(&self.info)
    }

    /// True when the adapter is a CPU rasteriser (lavapipe / llvmpipe).
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// Renders colour, depth (mm) and ids of every instance, with occlusion.
    ///
    /// # Errors
    /// [`RenderError`] for a bad view (size, depth range, intrinsics, pose, unknown mesh) or a
    /// GPU failure.
    pub fn render(&mut self, view: &View) -> Result<RenderOutput, RenderError> {
        let (out, _) = self.render_impl(view, true, false)?;
        out.ok_or_else(|| RenderError::Readback {
            message: "no frame produced".into(),
        })
    }

    /// Renders every instance with a non-zero id **alone** (no occluders, depth only), as
    /// bbox-cropped [`Silhouette`]s in instance order; all of them in one submission.
    ///
    /// # Errors
    /// As [`Renderer::render`].
    pub fn render_silhouettes(&mut self, view: &View) -> Result<Vec<Silhouette>, RenderError> {
        Ok(self.render_impl(view, false, true)?.1)
    }

    /// [`Renderer::render`] and [`Renderer::render_silhouettes`] in one submission and one
    /// readback (the synth's per-image workload).
    ///
    /// # Errors
    /// As [`Renderer::render`].
    pub fn render_with_silhouettes(
        &mut self,
        view: &View,
    ) -> Result<(RenderOutput, Vec<Silhouette>), RenderError> {
        let (out, sil) = self.render_impl(view, true, true)?;
        let out = out.ok_or_else(|| RenderError::Readback {
            message: "no frame produced".into(),
        })?;
        Ok((out, sil))
    }
}
