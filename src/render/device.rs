//! The adapter, the device and the two pipelines (full frame: colour + depth + ids;
//! silhouettes: depth only), made once per [`Renderer`].

use super::draw::DrawUniform;
use super::targets::{align_up, COLOR_FORMAT, DEPTH_MM_FORMAT, ID_FORMAT, ZBUF_FORMAT};
use super::upload::GpuVertex;
use super::{RenderError, Renderer, SHADER_WGSL};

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

pub(super) fn describe(info: &wgpu::AdapterInfo) -> String {
    format!(
        "{} ({:?}, {:?}, driver {} {})",
        info.name, info.backend, info.device_type, info.driver, info.driver_info
    )
}

/// The best adapter: Vulkan first; GL (EGL) only when Vulkan offers nothing (initialising EGL
/// without a display is slow and prints warnings). `WGPU_BACKEND` restricts the set.
fn select_adapter() -> Result<(wgpu::Instance, wgpu::Adapter), RenderError> {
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
    Ok((instance, adapter))
}

/// The bind-group layouts: per-draw uniforms (dynamic offset) and the mesh texture + sampler.
fn bind_group_layouts(device: &wgpu::Device) -> (wgpu::BindGroupLayout, wgpu::BindGroupLayout) {
    let uniform_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("draw uniforms"),
        entries: &[wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: true,
                min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<DrawUniform>() as u64),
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
    (uniform_layout, texture_layout)
}

/// The full-frame pipeline (`fs_main`: colour, depth mm, ids) and the silhouette pipeline
/// (`fs_depth`: depth mm only), no culling (BOP meshes are not consistently wound).
fn pipelines(
    device: &wgpu::Device,
    uniform_layout: &wgpu::BindGroupLayout,
    texture_layout: &wgpu::BindGroupLayout,
) -> (wgpu::RenderPipeline, wgpu::RenderPipeline) {
    let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("metapose shader"),
        source: wgpu::ShaderSource::Wgsl(SHADER_WGSL.into()),
    });
    let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("metapose layout"),
        bind_group_layouts: &[Some(uniform_layout), Some(texture_layout)],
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
    (main_pipeline, depth_pipeline)
}

impl Renderer {
    /// Creates the device, the pipelines and targets for `width × height` images.
    ///
    /// # Errors
    /// [`RenderError::NoAdapter`] when there is no GPU and no CPU driver (install lavapipe:
    /// `launch-free-scripts/env-render.sh`), [`RenderError::RequestDevice`],
    /// [`RenderError::BadSize`].
    pub fn new(width: u32, height: u32) -> Result<Self, RenderError> {
        let (instance, adapter) = select_adapter()?;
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
        let (uniform_layout, texture_layout) = bind_group_layouts(&device);
        let (main_pipeline, depth_pipeline) = pipelines(&device, &uniform_layout, &texture_layout);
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
        let (uniform_buf, uniform_bg) = make_uniforms(&device, &uniform_layout, uniform_stride, 16);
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
}

/// A uniform buffer for `capacity` draws `stride` bytes apart, and its bind group.
pub(super) fn make_uniforms(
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
