//! Mesh upload: vertex and index buffers and the texture's bind group, once per mesh.

use wgpu::util::DeviceExt;

use super::{MeshHandle, RenderError, Renderer};
use crate::mesh::{BoundingBox, Mesh};

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GpuVertex {
    position_mm: [f32; 3],
    normal: [f32; 3],
    color: [u8; 4],
    uv: [f32; 2],
}

impl GpuVertex {
    fn zeroed_vertex() -> Self {
        bytemuck::Zeroable::zeroed()
    }
}

/// A mesh on the GPU.
pub(super) struct GpuMesh {
    pub(super) vertices: wgpu::Buffer,
    pub(super) indices: wgpu::Buffer,
    /// Indices to draw (0 for a mesh without triangles: nothing is drawn).
    pub(super) index_count: u32,
    pub(super) textured: bool,
    pub(super) bind_group: wgpu::BindGroup,
    /// The model's bounding box, mm (for the silhouette windows).
    pub(super) bbox: BoundingBox,
}

impl Renderer {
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
}
