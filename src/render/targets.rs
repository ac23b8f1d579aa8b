//! Size-dependent render targets and readback buffers: the full frame's, the silhouette
//! atlas's and the per-draw uniforms, each re-created only when a frame needs more.

use super::device::make_uniforms;
use super::{RenderError, Renderer};

/// Colour target format.
pub(super) const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
/// Depth-in-mm target format (camera-frame z).
pub(super) const DEPTH_MM_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
/// Instance-id target format.
pub(super) const ID_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R16Uint;
/// The z-buffer's format.
pub(super) const ZBUF_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Row alignment of texture-to-buffer copies, bytes.
pub(super) const ROW_ALIGN: u32 = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;

/// Size-dependent targets of the full-frame pass.
pub(super) struct FrameTargets {
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) color: wgpu::Texture,
    pub(super) depth_mm: wgpu::Texture,
    pub(super) ids: wgpu::Texture,
    pub(super) _zbuf: wgpu::Texture,
    pub(super) views: [wgpu::TextureView; 4],
    pub(super) readback: wgpu::Buffer,
    /// Byte offsets of colour, depth and ids in `readback`.
    pub(super) offsets: [u64; 3],
    /// Padded bytes per row of colour, depth and ids.
    pub(super) rows: [u32; 3],
}

/// The silhouette atlas: instances rendered alone into disjoint tiles of one texture.
pub(super) struct Atlas {
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) depth_mm: wgpu::Texture,
    pub(super) views: [wgpu::TextureView; 2],
}

pub(super) fn align_up(v: u64, a: u64) -> u64 {
    v.div_ceil(a) * a
}

impl Renderer {
    pub(super) fn ensure_frame(&mut self, width: u32, height: u32) -> Result<(), RenderError> {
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

    pub(super) fn ensure_atlas(&mut self, width: u32, height: u32) {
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

    pub(super) fn ensure_uniforms(&mut self, draws: u64) {
        if draws <= self.uniform_capacity {
            return;
        }
        let cap = draws.next_power_of_two();
        let (b, g) = make_uniforms(&self.device, &self.uniform_layout, self.uniform_stride, cap);
        self.uniform_buf = b;
        self.uniform_bg = g;
        self.uniform_capacity = cap;
    }
}

/// A `width × height` 2D render target of `format`, usable as attachment plus `extra`.
pub(super) fn render_target(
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
