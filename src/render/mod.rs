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

pub mod projection;

use std::sync::mpsc;

use wgpu::util::DeviceExt;

use crate::camera::Intrinsics;
use crate::geometry::Pose;
use crate::mesh::{BoundingBox, Mesh};

/// The WGSL source of every pipeline (validated with naga in `tests/shader_validation.rs`).
pub const SHADER_WGSL: &str = include_str!("shader.wgsl");

const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_MM_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
const ID_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R16Uint;
const ZBUF_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
const ROW_ALIGN: u32 = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;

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

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuVertex {
    position_mm: [f32; 3],
    normal: [f32; 3],
    color: [u8; 4],
    uv: [f32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DrawUniform {
    model_view: [[f32; 4]; 4],
    proj: [[f32; 4]; 4],
    light_dir: [f32; 4],
    light_color: [f32; 4],
    params: [f32; 4],
    id: [u32; 4],
}

struct GpuMesh {
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
    textured: bool,
    bind_group: wgpu::BindGroup,
    bbox: BoundingBox,
}

/// Size-dependent targets of the full-frame pass.
struct FrameTargets {
    width: u32,
    height: u32,
    color: wgpu::Texture,
    depth_mm: wgpu::Texture,
    ids: wgpu::Texture,
    _zbuf: wgpu::Texture,
    views: [wgpu::TextureView; 4],
    readback: wgpu::Buffer,
    /// Byte offsets of colour, depth and ids in `readback`.
    offsets: [u64; 3],
    /// Padded bytes per row of colour, depth and ids.
    rows: [u32; 3],
}

/// The silhouette atlas: instances rendered alone into disjoint tiles of one texture.
struct Atlas {
    width: u32,
    height: u32,
    depth_mm: wgpu::Texture,
    views: [wgpu::TextureView; 2],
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

fn rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let ty = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    let backend = match info.backend {
        wgpu::Backend::Vulkan => 0,
        _ => 1,
    };
    (ty, backend)
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!(
        "{} ({:?}, {:?}, driver {} {})",
        info.name, info.backend, info.device_type, info.driver, info.driver_info
    )
}

fn align_up(v: u64, a: u64) -> u64 {
    v.div_ceil(a) * a
}

impl Renderer {
    /// Creates the device, the pipelines and targets for `width × height` images.
    ///
    /// # Errors
    /// [`RenderError::NoAdapter`] when there is no GPU and no CPU driver (install lavapipe:
    /// `launch-free-scripts/env-render.sh`), [`RenderError::RequestDevice`],
    /// [`RenderError::BadSize`].
    pub fn new(width: u32, height: u32) -> Result<Self, RenderError> {
        // Vulkan first; GL (EGL) only when Vulkan offers nothing: initialising EGL without a
        // display is slow and prints warnings. `WGPU_BACKEND` restricts the set.
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::VULKAN | wgpu::Backends::GL;
        let backends = desc.with_env().backends;
        let mut found = None;
        for b in [
            backends & wgpu::Backends::VULKAN,
            backends - wgpu::Backends::VULKAN,
        ] {
            if b.is_empty() {
                continue;
            }
            let mut desc = wgpu::InstanceDescriptor::new_without_display_handle().with_env();
            desc.backends = b;
            let instance = wgpu::Instance::new(desc);
            let mut adapters = pollster::block_on(instance.enumerate_adapters(b));
            adapters.sort_by_key(|a| rank(&a.get_info()));
            if let Some(a) = adapters.into_iter().next() {
                found = Some((instance, a));
                break;
            }
        }
        let Some((instance, adapter)) = found else {
            return Err(RenderError::NoAdapter {
                details: format!(
                    "no adapter for backends {backends:?}; VK_ICD_FILENAMES={:?}",
                    std::env::var("VK_ICD_FILENAMES").ok()
                ),
            });
        };
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("metapose renderer"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|source| RenderError::RequestDevice {
            adapter: describe(&info),
            source,
        })?;
        let max_side = limits.max_texture_dimension_2d;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("metapose shader"),
            source: wgpu::ShaderSource::Wgsl(SHADER_WGSL.into()),
        });
        let uniform_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("draw uniforms"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: wgpu::BufferSize::new(
                        std::mem::size_of::<DrawUniform>() as u64
                    ),
                },
                count: None,
            }],
        });
        let texture_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("mesh texture"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("metapose layout"),
            bind_group_layouts: &[Some(&uniform_layout), Some(&texture_layout)],
            immediate_size: 0,
        });
        let vertex_attrs = wgpu::vertex_attr_array![
            0 => Float32x3, 1 => Float32x3, 2 => Unorm8x4, 3 => Float32x2
        ];
        let vertex_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<GpuVertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &vertex_attrs,
        };
        let primitive = wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            cull_mode: None,
            ..Default::default()
        };
        let depth_stencil = Some(wgpu::DepthStencilState {
            format: ZBUF_FORMAT,
            depth_write_enabled: Some(true),
            depth_compare: Some(wgpu::CompareFunction::Less),
            stencil: Default::default(),
            bias: Default::default(),
        });
        let target = |format| {
            Some(wgpu::ColorTargetState {
                format,
                blend: None,
                write_mask: wgpu::ColorWrites::ALL,
            })
        };
        let make = |label, entry, targets: &[Option<wgpu::ColorTargetState>]| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[Some(vertex_layout.clone())],
                },
                primitive,
                depth_stencil: depth_stencil.clone(),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    targets,
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let main_pipeline = make(
            "main",
            "fs_main",
            &[
                target(COLOR_FORMAT),
                target(DEPTH_MM_FORMAT),
                target(ID_FORMAT),
            ],
        );
        let depth_pipeline = make("silhouette", "fs_depth", &[target(DEPTH_MM_FORMAT)]);
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("mesh texture sampler"),
            address_mode_u: wgpu::AddressMode::Repeat,
            address_mode_v: wgpu::AddressMode::Repeat,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        let align = limits.min_uniform_buffer_offset_alignment.max(16) as u64;
        let uniform_stride = align_up(std::mem::size_of::<DrawUniform>() as u64, align);
        let (uniform_buf, uniform_bg) =
            Self::make_uniforms(&device, &uniform_layout, uniform_stride, 16);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu {
                during: "pipeline creation",
                message: e.to_string(),
            });
        }
        let mut r = Renderer {
            _instance: instance,
            info,
            device,
            queue,
            main_pipeline,
            depth_pipeline,
            uniform_layout,
            texture_layout,
            sampler,
            uniform_stride,
            uniform_capacity: 16,
            uniform_buf,
            uniform_bg,
            meshes: Vec::new(),
            max_side,
            frame: None,
            atlas: None,
            sil_readback: None,
            uniform_scratch: Vec::new(),
        };
        r.ensure_frame(width, height)?;
        Ok(r)
    }

    fn make_uniforms(
        device: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        stride: u64,
        capacity: u64,
    ) -> (wgpu::Buffer, wgpu::BindGroup) {
        let buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("draw uniforms"),
            size: stride * capacity,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bg = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("draw uniforms"),
            layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &buf,
                    offset: 0,
                    size: wgpu::BufferSize::new(std::mem::size_of::<DrawUniform>() as u64),
                }),
            }],
        });
        (buf, bg)
    }

    /// The adapter in use: name, backend, type and driver (e.g. `llvmpipe (LLVM 15.0.6, 256
    /// bits) (Vulkan, Cpu, driver llvmpipe Mesa 22.3.6 …)`).
    pub fn adapter_info(&self) -> String {
        describe(&self.info)
    }

    /// True when the adapter is a CPU rasteriser (lavapipe / llvmpipe).
    pub fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// Uploads a mesh (vertex and index buffers, texture) once; draw it through the handle.
    ///
    /// # Errors
    /// [`RenderError::BadMesh`] when the mesh is inconsistent ([`Mesh::validate`]),
    /// [`RenderError::Gpu`] when the upload fails.
    pub fn add_mesh(&mut self, mesh: &Mesh) -> Result<MeshHandle, RenderError> {
        mesh.validate().map_err(|e| RenderError::BadMesh {
            message: e.to_string(),
        })?;
        let n = mesh.positions_mm.len();
        let normals = if mesh.normals.len() == n {
            std::borrow::Cow::Borrowed(&mesh.normals)
        } else {
            std::borrow::Cow::Owned(crate::mesh::compute_normals(
                &mesh.positions_mm,
                &mesh.triangles,
            ))
        };
        let textured = mesh.texture.is_some() && mesh.uvs.is_some();
        let mut verts: Vec<GpuVertex> = (0..n)
            .map(|i| {
                let c = mesh.colors[i];
                GpuVertex {
                    position_mm: mesh.positions_mm[i],
                    normal: normals[i],
                    color: [c[0], c[1], c[2], 255],
                    uv: mesh.uvs.as_ref().map_or([0.0, 0.0], |u| u[i]),
                }
            })
            .collect();
        if verts.is_empty() {
            verts.push(GpuVertex::zeroed_vertex());
        }
        let mut indices: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
        let index_count = indices.len() as u32;
        if indices.is_empty() {
            indices.extend([0, 0, 0]);
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let vertices = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("mesh vertices"),
                contents: bytemuck::cast_slice(&verts),
                usage: wgpu::BufferUsages::VERTEX,
            });
        let index_buf = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("mesh indices"),
                contents: bytemuck::cast_slice(&indices),
                usage: wgpu::BufferUsages::INDEX,
            });
        let rgba = match (&mesh.texture, textured) {
            (Some(t), true) => {
                let mut t = std::borrow::Cow::Borrowed(t);
                if t.width() > self.max_side || t.height() > self.max_side {
                    let s = self.max_side as f64 / t.width().max(t.height()) as f64;
                    t = std::borrow::Cow::Owned(image::imageops::resize(
                        t.as_ref(),
                        ((t.width() as f64 * s) as u32).max(1),
                        ((t.height() as f64 * s) as u32).max(1),
                        image::imageops::FilterType::Triangle,
                    ));
                }
                image::DynamicImage::ImageRgb8(t.into_owned()).to_rgba8()
            }
            _ => image::RgbaImage::from_pixel(1, 1, image::Rgba([255; 4])),
        };
        let texture = self.device.create_texture_with_data(
            &self.queue,
            &wgpu::TextureDescriptor {
                label: Some("mesh texture"),
                size: wgpu::Extent3d {
                    width: rgba.width(),
                    height: rgba.height(),
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::Rgba8Unorm,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            },
            wgpu::util::TextureDataOrder::LayerMajor,
            rgba.as_raw(),
        );
        let view = texture.create_view(&Default::default());
        let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("mesh texture"),
            layout: &self.texture_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Sampler(&self.sampler),
                },
            ],
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu {
                during: "mesh upload",
                message: e.to_string(),
            });
        }
        self.meshes.push(GpuMesh {
            vertices,
            indices: index_buf,
            index_count,
            textured,
            bind_group,
            bbox: mesh.bounding_box_mm(),
        });
        Ok(MeshHandle(self.meshes.len() - 1))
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

    fn check_view(&self, view: &View) -> Result<(), RenderError> {
        if view.width == 0
            || view.height == 0
            || view.width > self.max_side
            || view.height > self.max_side
        {
            return Err(RenderError::BadSize {
                width: view.width,
                height: view.height,
                max: self.max_side,
            });
        }
        if !(view.near_mm > 0.0 && view.far_mm > view.near_mm && view.far_mm.is_finite()) {
            return Err(RenderError::BadDepthRange {
                near_mm: view.near_mm,
                far_mm: view.far_mm,
            });
        }
        view.intrinsics.validate()?;
        for (index, inst) in view.instances.iter().enumerate() {
            if inst.mesh.0 >= self.meshes.len() {
                return Err(RenderError::UnknownMesh {
                    handle: inst.mesh.0,
                    count: self.meshes.len(),
                });
            }
            if !inst.pose.is_finite() {
                return Err(RenderError::BadPose { index, id: inst.id });
            }
        }
        Ok(())
    }

    fn ensure_frame(&mut self, width: u32, height: u32) -> Result<(), RenderError> {
        if let Some(f) = &self.frame {
            if f.width == width && f.height == height {
                return Ok(());
            }
        }
        if width == 0 || height == 0 || width > self.max_side || height > self.max_side {
            return Err(RenderError::BadSize {
                width,
                height,
                max: self.max_side,
            });
        }
        let tex =
            |label, format, extra| render_target(&self.device, label, width, height, format, extra);
        let src = wgpu::TextureUsages::COPY_SRC;
        let color = tex("colour", COLOR_FORMAT, src);
        let depth_mm = tex("depth mm", DEPTH_MM_FORMAT, src);
        let ids = tex("ids", ID_FORMAT, src);
        let zbuf = tex("z-buffer", ZBUF_FORMAT, wgpu::TextureUsages::empty());
        let views = [&color, &depth_mm, &ids, &zbuf].map(|t| t.create_view(&Default::default()));
        let rows = [4u32, 4, 2].map(|b| align_up((width * b) as u64, ROW_ALIGN as u64) as u32);
        let sizes = rows.map(|r| r as u64 * height as u64);
        let offsets = [0, sizes[0], sizes[0] + sizes[1]];
        let readback = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("frame readback"),
            size: sizes.iter().sum(),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        self.frame = Some(FrameTargets {
            width,
            height,
            color,
            depth_mm,
            ids,
            _zbuf: zbuf,
            views,
            readback,
            offsets,
            rows,
        });
        Ok(())
    }

    fn ensure_atlas(&mut self, width: u32, height: u32) {
        if let Some(a) = &self.atlas {
            if a.width >= width && a.height >= height {
                return;
            }
        }
        let (old_w, old_h) = self.atlas.as_ref().map_or((0, 0), |a| (a.width, a.height));
        let width = width.max(old_w).min(self.max_side);
        let height = align_up(height.max(old_h) as u64, 64).min(self.max_side as u64) as u32;
        let tex =
            |label, format, extra| render_target(&self.device, label, width, height, format, extra);
        let depth_mm = tex(
            "silhouette depth mm",
            DEPTH_MM_FORMAT,
            wgpu::TextureUsages::COPY_SRC,
        );
        let zbuf = tex(
            "silhouette z-buffer",
            ZBUF_FORMAT,
            wgpu::TextureUsages::empty(),
        );
        let views = [&depth_mm, &zbuf].map(|t| t.create_view(&Default::default()));
        self.atlas = Some(Atlas {
            width,
            height,
            depth_mm,
            views,
        });
    }

    fn ensure_uniforms(&mut self, draws: u64) {
        if draws <= self.uniform_capacity {
            return;
        }
        let cap = draws.next_power_of_two();
        let (b, g) =
            Self::make_uniforms(&self.device, &self.uniform_layout, self.uniform_stride, cap);
        self.uniform_buf = b;
        self.uniform_bg = g;
        self.uniform_capacity = cap;
    }

    fn render_impl(
        &mut self,
        view: &View,
        main: bool,
        silhouettes: bool,
    ) -> Result<(Option<RenderOutput>, Vec<Silhouette>), RenderError> {
        self.check_view(view)?;
        let (w, h) = (view.width, view.height);
        if main {
            self.ensure_frame(w, h)?;
        }
        let k = &view.intrinsics;

        // Silhouette tiles: conservative windows, shelf-packed into an atlas `w` wide.
        let mut tiles: Vec<(usize, PixelRect, [u32; 2])> = Vec::new(); // (instance, rect, atlas xy)
        let mut empty: Vec<(usize, PixelRect)> = Vec::new();
        if silhouettes {
            let mut rects: Vec<(usize, PixelRect)> = Vec::new();
            for (i, inst) in view.instances.iter().enumerate() {
                if inst.id == 0 {
                    continue;
                }
                let r = window(
                    &self.meshes[inst.mesh.0].bbox,
                    &inst.pose,
                    k,
                    [w, h],
                    view.silhouette_margin_px,
                    view.near_mm,
                );
                if r.is_empty() || self.meshes[inst.mesh.0].index_count == 0 {
                    empty.push((i, PixelRect::default()));
                } else {
                    rects.push((i, r));
                }
            }
            let mut order: Vec<usize> = (0..rects.len()).collect();
            order.sort_by_key(|&j| std::cmp::Reverse(rects[j].1.height));
            // Shelf packing, the atlas as wide as the widest window could be; wider when that
            // would make it too tall.
            let base_w = (w + 2 * view.silhouette_margin_px).min(self.max_side);
            for atlas_w in [base_w, self.max_side] {
                tiles.clear();
                let (mut x, mut y, mut shelf) = (0u32, 0u32, 0u32);
                for &j in &order {
                    let (i, r) = rects[j];
                    if x + r.width > atlas_w {
                        x = 0;
                        y += shelf;
                        shelf = 0;
                    }
                    tiles.push((i, r, [x, y]));
                    x += r.width;
                    shelf = shelf.max(r.height);
                }
                let atlas_h = y + shelf;
                if atlas_h <= self.max_side {
                    if !tiles.is_empty() {
                        self.ensure_atlas(atlas_w, atlas_h);
                    }
                    break;
                }
                if atlas_w == self.max_side {
                    return Err(RenderError::BadSize {
                        width: atlas_w,
                        height: atlas_h,
                        max: self.max_side,
                    });
                }
            }
        }

        // Uniforms: main draws first, then one per tile.
        let n_main = if main { view.instances.len() } else { 0 };
        let n_draws = (n_main + tiles.len()) as u64;
        self.ensure_uniforms(n_draws.max(1));
        let stride = self.uniform_stride as usize;
        self.uniform_scratch.clear();
        self.uniform_scratch.resize(stride * n_draws as usize, 0);
        let full_proj = projection::projection(k, w, h, [0.0, 0.0], view.near_mm, view.far_mm);
        let l = view.light;
        let make = |inst: &Instance, proj: projection::Mat4, textured: bool| {
            let r = &inst.pose.rotation;
            let t = &inst.pose.translation_mm;
            let mut mv = [[0.0f32; 4]; 4];
            for c in 0..3 {
                for rr in 0..3 {
                    mv[c][rr] = r[(rr, c)] as f32;
                }
            }
            mv[3] = [t.x as f32, t.y as f32, t.z as f32, 1.0];
            DrawUniform {
                model_view: mv,
                proj,
                light_dir: [
                    l.direction_cam[0],
                    l.direction_cam[1],
                    l.direction_cam[2],
                    0.0,
                ],
                light_color: [l.color[0], l.color[1], l.color[2], 1.0],
                params: [l.ambient, l.diffuse, if textured { 1.0 } else { 0.0 }, 0.0],
                id: [inst.id as u32, 0, 0, 0],
            }
        };
        let mut slot = 0usize;
        let mut put = |u: DrawUniform, scratch: &mut Vec<u8>| {
            scratch[slot * stride..slot * stride + std::mem::size_of::<DrawUniform>()]
                .copy_from_slice(bytemuck::bytes_of(&u));
            slot += 1;
        };
        if main {
            for inst in view.instances {
                let u = make(inst, full_proj, self.meshes[inst.mesh.0].textured);
                put(u, &mut self.uniform_scratch);
            }
        }
        for (i, r, _) in &tiles {
            let proj = projection::projection(
                k,
                r.width,
                r.height,
                [r.x as f64, r.y as f64],
                view.near_mm,
                view.far_mm,
            );
            let u = make(&view.instances[*i], proj, false);
            put(u, &mut self.uniform_scratch);
        }
        if n_draws > 0 {
            self.queue
                .write_buffer(&self.uniform_buf, 0, &self.uniform_scratch);
        }

        // Silhouette readback layout: one 256-aligned block per tile.
        let mut sil_offsets = Vec::with_capacity(tiles.len());
        let mut sil_total = 0u64;
        for (_, r, _) in &tiles {
            let row = align_up(r.width as u64 * 4, ROW_ALIGN as u64);
            sil_offsets.push((sil_total, row as u32));
            sil_total += row * r.height as u64;
        }
        if sil_total > 0
            && self
                .sil_readback
                .as_ref()
                .is_none_or(|(_, s)| *s < sil_total)
        {
            let size = sil_total.next_power_of_two().max(1 << 16);
            let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("silhouette readback"),
                size,
                usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                mapped_at_creation: false,
            });
            self.sil_readback = Some((buf, size));
        }

        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("metapose frame"),
            });
        let bg = view.background_rgb.map(|c| c as f64 / 255.0);
        let clear = |c: wgpu::Color| wgpu::Operations {
            load: wgpu::LoadOp::Clear(c),
            store: wgpu::StoreOp::Store,
        };
        let zclear = Some(wgpu::Operations {
            load: wgpu::LoadOp::Clear(1.0),
            store: wgpu::StoreOp::Discard,
        });
        let mut slot = 0u32;
        if main {
            let f = self.frame.as_ref().expect("frame targets ensured above");
            {
                let attach = |v, c| {
                    Some(wgpu::RenderPassColorAttachment {
                        view: v,
                        depth_slice: None,
                        resolve_target: None,
                        ops: clear(c),
                    })
                };
                let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("main"),
                    color_attachments: &[
                        attach(
                            &f.views[0],
                            wgpu::Color {
                                r: bg[0],
                                g: bg[1],
                                b: bg[2],
                                a: 1.0,
                            },
                        ),
                        attach(&f.views[1], wgpu::Color::TRANSPARENT),
                        attach(&f.views[2], wgpu::Color::TRANSPARENT),
                    ],
                    depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                        view: &f.views[3],
                        depth_ops: zclear,
                        stencil_ops: None,
                    }),
                    ..Default::default()
                });
                pass.set_pipeline(&self.main_pipeline);
                for inst in view.instances {
                    let m = &self.meshes[inst.mesh.0];
                    let off = slot * self.uniform_stride as u32;
                    slot += 1;
                    if m.index_count == 0 {
                        continue;
                    }
                    pass.set_bind_group(0, &self.uniform_bg, &[off]);
                    pass.set_bind_group(1, &m.bind_group, &[]);
                    pass.set_vertex_buffer(0, m.vertices.slice(..));
                    pass.set_index_buffer(m.indices.slice(..), wgpu::IndexFormat::Uint32);
                    pass.draw_indexed(0..m.index_count, 0, 0..1);
                }
            }
            for (i, t) in [&f.color, &f.depth_mm, &f.ids].into_iter().enumerate() {
                enc.copy_texture_to_buffer(
                    t.as_image_copy(),
                    wgpu::TexelCopyBufferInfo {
                        buffer: &f.readback,
                        layout: wgpu::TexelCopyBufferLayout {
                            offset: f.offsets[i],
                            bytes_per_row: Some(f.rows[i]),
                            rows_per_image: Some(f.height),
                        },
                    },
                    wgpu::Extent3d {
                        width: f.width,
                        height: f.height,
                        depth_or_array_layers: 1,
                    },
                );
            }
        }
        if !tiles.is_empty() {
            let a = self.atlas.as_ref().expect("atlas ensured above");
            let (rb, _) = self.sil_readback.as_ref().expect("readback ensured above");
            {
                let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("silhouettes"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &a.views[0],
                        depth_slice: None,
                        resolve_target: None,
                        ops: clear(wgpu::Color::TRANSPARENT),
                    })],
                    depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                        view: &a.views[1],
                        depth_ops: zclear,
                        stencil_ops: None,
                    }),
                    ..Default::default()
                });
                pass.set_pipeline(&self.depth_pipeline);
                for (i, r, xy) in &tiles {
                    let m = &self.meshes[view.instances[*i].mesh.0];
                    let off = slot * self.uniform_stride as u32;
                    slot += 1;
                    pass.set_viewport(
                        xy[0] as f32,
                        xy[1] as f32,
                        r.width as f32,
                        r.height as f32,
                        0.0,
                        1.0,
                    );
                    pass.set_scissor_rect(xy[0], xy[1], r.width, r.height);
                    pass.set_bind_group(0, &self.uniform_bg, &[off]);
                    pass.set_bind_group(1, &m.bind_group, &[]);
                    pass.set_vertex_buffer(0, m.vertices.slice(..));
                    pass.set_index_buffer(m.indices.slice(..), wgpu::IndexFormat::Uint32);
                    pass.draw_indexed(0..m.index_count, 0, 0..1);
                }
            }
            for ((_, r, xy), (off, row)) in tiles.iter().zip(&sil_offsets) {
                enc.copy_texture_to_buffer(
                    wgpu::TexelCopyTextureInfo {
                        texture: &a.depth_mm,
                        mip_level: 0,
                        origin: wgpu::Origin3d {
                            x: xy[0],
                            y: xy[1],
                            z: 0,
                        },
                        aspect: wgpu::TextureAspect::All,
                    },
                    wgpu::TexelCopyBufferInfo {
                        buffer: rb,
                        layout: wgpu::TexelCopyBufferLayout {
                            offset: *off,
                            bytes_per_row: Some(*row),
                            rows_per_image: Some(r.height),
                        },
                    },
                    wgpu::Extent3d {
                        width: r.width,
                        height: r.height,
                        depth_or_array_layers: 1,
                    },
                );
            }
        }
        self.queue.submit([enc.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu {
                during: "rendering",
                message: e.to_string(),
            });
        }

        // Map what was written, wait once.
        let (tx, rx) = mpsc::channel();
        let mut pending = 0;
        if main {
            let f = self.frame.as_ref().expect("frame targets ensured above");
            let tx = tx.clone();
            f.readback
                .slice(..)
                .map_async(wgpu::MapMode::Read, move |r| {
                    let _ = tx.send(r);
                });
            pending += 1;
        }
        if sil_total > 0 {
            let (rb, _) = self.sil_readback.as_ref().expect("readback ensured above");
            let tx = tx.clone();
            rb.slice(..sil_total)
                .map_async(wgpu::MapMode::Read, move |r| {
                    let _ = tx.send(r);
                });
            pending += 1;
        }
        drop(tx);
        if pending > 0 {
            self.device
                .poll(wgpu::PollType::wait_indefinitely())
                .map_err(|e| RenderError::Readback {
                    message: e.to_string(),
                })?;
            for _ in 0..pending {
                rx.recv()
                    .map_err(|e| RenderError::Readback {
                        message: e.to_string(),
                    })?
                    .map_err(|e| RenderError::Readback {
                        message: e.to_string(),
                    })?;
            }
        }
        let map_err = |e: wgpu::MapRangeError| RenderError::Readback {
            message: e.to_string(),
        };

        let out = if main {
            let f = self.frame.as_ref().expect("frame targets ensured above");
            let (wu, hu) = (f.width as usize, f.height as usize);
            let data = f.readback.slice(..).get_mapped_range().map_err(map_err)?;
            let mut color = Vec::with_capacity(wu * hu * 3);
            let mut depth_mm = Vec::with_capacity(wu * hu);
            let mut ids = Vec::with_capacity(wu * hu);
            for y in 0..hu {
                let row = &data[f.offsets[0] as usize + y * f.rows[0] as usize..][..wu * 4];
                for px in row.chunks_exact(4) {
                    color.extend_from_slice(&px[..3]);
                }
                let row = &data[f.offsets[1] as usize + y * f.rows[1] as usize..][..wu * 4];
                depth_mm.extend(
                    row.chunks_exact(4)
                        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                );
                let row = &data[f.offsets[2] as usize + y * f.rows[2] as usize..][..wu * 2];
                ids.extend(
                    row.chunks_exact(2)
                        .map(|b| u16::from_le_bytes([b[0], b[1]])),
                );
            }
            drop(data);
            f.readback.unmap();
            let color = image::RgbImage::from_raw(f.width, f.height, color).ok_or_else(|| {
                RenderError::Readback {
                    message: "colour buffer has the wrong size".into(),
                }
            })?;
            Some(RenderOutput {
                width: f.width,
                height: f.height,
                color,
                depth_mm,
                ids,
            })
        } else {
            None
        };

        let mut sils: Vec<Silhouette> = Vec::with_capacity(tiles.len() + empty.len());
        if sil_total > 0 {
            let (rb, _) = self.sil_readback.as_ref().expect("readback ensured above");
            let data = rb.slice(..sil_total).get_mapped_range().map_err(map_err)?;
            for ((i, r, _), (off, row)) in tiles.iter().zip(&sil_offsets) {
                let mut d = Vec::with_capacity((r.width * r.height) as usize);
                for y in 0..r.height as usize {
                    let s = &data[*off as usize + y * *row as usize..][..r.width as usize * 4];
                    d.extend(
                        s.chunks_exact(4)
                            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                    );
                }
                sils.push(Silhouette {
                    id: view.instances[*i].id,
                    instance: *i,
                    rect: *r,
                    depth_mm: d,
                });
            }
            drop(data);
            rb.unmap();
        }
        for (i, r) in empty {
            sils.push(Silhouette {
                id: view.instances[i].id,
                instance: i,
                rect: r,
                depth_mm: Vec::new(),
            });
        }
        sils.sort_by_key(|s| s.instance);
        Ok((out, sils))
    }
}

impl GpuVertex {
    fn zeroed_vertex() -> Self {
        bytemuck::Zeroable::zeroed()
    }
}

/// Conservative image window of a mesh at a pose: its model bounding box projected, widened by
/// a pixel and clipped to the image grown by `margin` px per side; that whole area when a
/// corner is not in front of the near plane; empty when it misses the area or lies behind.
fn window(
    bbox: &BoundingBox,
    pose: &Pose,
    k: &Intrinsics,
    size: [u32; 2],
    margin: u32,
    near_mm: f32,
) -> PixelRect {
    let m = margin as f64;
    let (lo_u, lo_v) = (-m, -m);
    let (hi_u, hi_v) = (size[0] as f64 + m, size[1] as f64 + m);
    let area = PixelRect {
        x: -(margin as i32),
        y: -(margin as i32),
        width: size[0] + 2 * margin,
        height: size[1] + 2 * margin,
    };
    let corners = bbox.corners_mm().map(|c| pose.transform(&c));
    let behind = corners.iter().filter(|p| p.z <= near_mm as f64).count();
    if behind == corners.len() {
        return PixelRect::default();
    }
    if behind > 0 {
        return area;
    }
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &corners {
        let Some(px) = k.project(p) else {
            return area;
        };
        u0 = u0.min(px.x);
        v0 = v0.min(px.y);
        u1 = u1.max(px.x);
        v1 = v1.max(px.y);
    }
    // Pixels whose centres can be covered: ceil(u0)..=floor(u1); one pixel of margin each side.
    let x0 = (u0.floor() - 1.0).max(lo_u);
    let y0 = (v0.floor() - 1.0).max(lo_v);
    let x1 = (u1.ceil() + 2.0).min(hi_u);
    let y1 = (v1.ceil() + 2.0).min(hi_v);
    if !(x1 > x0 && y1 > y0) {
        return PixelRect::default();
    }
    PixelRect {
        x: x0 as i32,
        y: y0 as i32,
        width: (x1 - x0) as u32,
        height: (y1 - y0) as u32,
    }
}

/// A `width × height` 2D render target of `format`, usable as attachment plus `extra`.
fn render_target(
    device: &wgpu::Device,
    label: &str,
    width: u32,
    height: u32,
    format: wgpu::TextureFormat,
    extra: wgpu::TextureUsages,
) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | extra,
        view_formats: &[],
    })
}
