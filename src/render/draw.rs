//! One frame: the silhouette plan, the per-draw uniforms, the two passes in one submission, and
//! the blocking readback into [`RenderOutput`] and [`Silhouette`]s.

use std::sync::mpsc;

use super::atlas::{pack, window, Tile};
use super::projection;
use super::targets::{align_up, ROW_ALIGN};
use super::{Instance, PixelRect, RenderError, RenderOutput, Renderer, Silhouette, View};

/// Per-draw uniforms (std140-compatible layout, matching `shader.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct DrawUniform {
    model_view: [[f32; 4]; 4],
    proj: [[f32; 4]; 4],
    light_dir: [f32; 4],
    light_color: [f32; 4],
    params: [f32; 4],
    id: [u32; 4],
}

impl DrawUniform {
    /// The uniforms of one instance drawn through `proj` under the view's light.
    fn new(inst: &Instance, proj: projection::Mat4, textured: bool, l: &super::Light) -> Self {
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
    }
}

/// Where each tile's depth lands in the silhouette readback buffer: (byte offset, padded bytes
/// per row) per tile, and the total.
struct SilhouetteLayout {
    blocks: Vec<(u64, u32)>,
    total: u64,
}

impl Renderer {
    pub(super) fn check_view(&self, view: &View) -> Result<(), RenderError> {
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

    /// Renders the full frame (`main`) and/or every instance with a non-zero id alone
    /// (`silhouettes`) in one submission and one readback.
    pub(super) fn render_impl(
        &mut self,
        view: &View,
        main: bool,
        silhouettes: bool,
    ) -> Result<(Option<RenderOutput>, Vec<Silhouette>), RenderError> {
        self.check_view(view)?;
        if main {
            self.ensure_frame(view.width, view.height)?;
        }
        let (tiles, empty) = if silhouettes {
            self.plan_silhouettes(view)?
        } else {
            (Vec::new(), Vec::new())
        };
        self.write_uniforms(view, main, &tiles);
        let layout = self.silhouette_readback(&tiles);
        self.encode_and_submit(view, main, &tiles, &layout)?;
        self.wait_for_readback(main, layout.total)?;
        let out = if main { Some(self.read_frame()?) } else { None };
        let sils = self.read_silhouettes(view, &tiles, &layout, empty)?;
        Ok((out, sils))
    }

    /// Each silhouette's conservative window, shelf-packed into the atlas (made large enough);
    /// the indices of instances whose window is empty (off the image, behind the camera, no
    /// triangles) come back apart, to be reported with an empty silhouette.
    fn plan_silhouettes(&mut self, view: &View) -> Result<(Vec<Tile>, Vec<usize>), RenderError> {
        let (w, h) = (view.width, view.height);
        let mut rects: Vec<(usize, PixelRect)> = Vec::new();
        let mut empty: Vec<usize> = Vec::new();
        for (i, inst) in view.instances.iter().enumerate() {
            if inst.id == 0 {
                continue;
            }
            let r = window(
                &self.meshes[inst.mesh.0].bbox,
                &inst.pose,
                &view.intrinsics,
                [w, h],
                view.silhouette_margin_px,
                view.near_mm,
            );
            if r.is_empty() || self.meshes[inst.mesh.0].index_count == 0 {
                empty.push(i);
            } else {
                rects.push((i, r));
            }
        }
        // The atlas as wide as the widest window could be; wider when that would make it too
        // tall.
        let base_w = (w + 2 * view.silhouette_margin_px).min(self.max_side);
        let packing = pack(&rects, base_w, self.max_side).map_err(|(width, height)| {
            RenderError::BadSize {
                width,
                height,
                max: self.max_side,
            }
        })?;
        if !packing.tiles.is_empty() {
            self.ensure_atlas(packing.width, packing.height);
        }
        Ok((packing.tiles, empty))
    }

    /// The uniforms of every draw: the full frame's first (one per instance), then one per
    /// tile (each tile's projection shifted to its window).
    fn write_uniforms(&mut self, view: &View, main: bool, tiles: &[Tile]) {
        let k = &view.intrinsics;
        let n_main = if main { view.instances.len() } else { 0 };
        let n_draws = (n_main + tiles.len()) as u64;
        self.ensure_uniforms(n_draws.max(1));
        let stride = self.uniform_stride as usize;
        self.uniform_scratch.clear();
        self.uniform_scratch.resize(stride * n_draws as usize, 0);
        let full_proj = projection::projection(
            k,
            view.width,
            view.height,
            [0.0, 0.0],
            view.near_mm,
            view.far_mm,
        );
        let mut slot = 0usize;
        let mut put = |u: DrawUniform, scratch: &mut Vec<u8>| {
            scratch[slot * stride..slot * stride + std::mem::size_of::<DrawUniform>()]
                .copy_from_slice(bytemuck::bytes_of(&u));
            slot += 1;
        };
        if main {
            for inst in view.instances {
                let textured = self.meshes[inst.mesh.0].textured;
                let u = DrawUniform::new(inst, full_proj, textured, &view.light);
                put(u, &mut self.uniform_scratch);
            }
        }
        for t in tiles {
            let r = &t.rect;
            let proj = projection::projection(
                k,
                r.width,
                r.height,
                [r.x as f64, r.y as f64],
                view.near_mm,
                view.far_mm,
            );
            let u = DrawUniform::new(&view.instances[t.instance], proj, false, &view.light);
            put(u, &mut self.uniform_scratch);
        }
        if n_draws > 0 {
            self.queue
                .write_buffer(&self.uniform_buf, 0, &self.uniform_scratch);
        }
    }

    /// One 256-aligned block per tile in the silhouette readback buffer (grown when needed).
    fn silhouette_readback(&mut self, tiles: &[Tile]) -> SilhouetteLayout {
        let mut blocks = Vec::with_capacity(tiles.len());
        let mut total = 0u64;
        for t in tiles {
            let row = align_up(t.rect.width as u64 * 4, ROW_ALIGN as u64);
            blocks.push((total, row as u32));
            total += row * t.rect.height as u64;
        }
        if total > 0 && self.sil_readback.as_ref().is_none_or(|(_, s)| *s < total) {
            let size = total.next_power_of_two().max(1 << 16);
            let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("silhouette readback"),
                size,
                usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                mapped_at_creation: false,
            });
            self.sil_readback = Some((buf, size));
        }
        SilhouetteLayout { blocks, total }
    }

    /// Encodes the full-frame pass and the silhouette pass with their copies into the readback
    /// buffers, and submits them.
    fn encode_and_submit(
        &self,
        view: &View,
        main: bool,
        tiles: &[Tile],
        layout: &SilhouetteLayout,
    ) -> Result<(), RenderError> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("metapose frame"),
            });
        let mut slot = 0u32;
        if main {
            self.encode_frame(&mut enc, view, &mut slot);
        }
        if !tiles.is_empty() {
            self.encode_silhouettes(&mut enc, view, tiles, layout, &mut slot);
        }
        self.queue.submit([enc.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu {
                during: "rendering",
                message: e.to_string(),
            });
        }
        Ok(())
    }

    /// The full-frame pass (colour, depth mm, ids with occlusion) and its copies; advances
    /// `slot` past its draws.
    fn encode_frame(&self, enc: &mut wgpu::CommandEncoder, view: &View, slot: &mut u32) {
        let f = self.frame.as_ref().expect("frame targets ensured above");
        let bg = view.background_rgb.map(|c| c as f64 / 255.0);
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
                    depth_ops: zclear(),
                    stencil_ops: None,
                }),
                ..Default::default()
            });
            pass.set_pipeline(&self.main_pipeline);
            for inst in view.instances {
                let m = &self.meshes[inst.mesh.0];
                let off = *slot * self.uniform_stride as u32;
                *slot += 1;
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

    /// The silhouette pass (each tile's instance alone, depth only, in its atlas tile) and the
    /// tiles' copies; advances `slot` past its draws.
    fn encode_silhouettes(
        &self,
        enc: &mut wgpu::CommandEncoder,
        view: &View,
        tiles: &[Tile],
        layout: &SilhouetteLayout,
        slot: &mut u32,
    ) {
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
                    depth_ops: zclear(),
                    stencil_ops: None,
                }),
                ..Default::default()
            });
            pass.set_pipeline(&self.depth_pipeline);
            for t in tiles {
                let (r, xy) = (&t.rect, t.at);
                let m = &self.meshes[view.instances[t.instance].mesh.0];
                let off = *slot * self.uniform_stride as u32;
                *slot += 1;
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
        for (t, (off, row)) in tiles.iter().zip(&layout.blocks) {
            enc.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: &a.depth_mm,
                    mip_level: 0,
                    origin: wgpu::Origin3d {
                        x: t.at[0],
                        y: t.at[1],
                        z: 0,
                    },
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: rb,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: *off,
                        bytes_per_row: Some(*row),
                        rows_per_image: Some(t.rect.height),
                    },
                },
                wgpu::Extent3d {
                    width: t.rect.width,
                    height: t.rect.height,
                    depth_or_array_layers: 1,
                },
            );
        }
    }

    /// Maps what was written and waits once for the GPU.
    fn wait_for_readback(&self, main: bool, sil_total: u64) -> Result<(), RenderError> {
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
        Ok(())
    }

    /// The mapped full frame, unpadded into colour, depth and ids.
    fn read_frame(&self) -> Result<RenderOutput, RenderError> {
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
        Ok(RenderOutput {
            width: f.width,
            height: f.height,
            color,
            depth_mm,
            ids,
        })
    }

    /// The mapped tiles as silhouettes, plus the empty ones, in instance order.
    fn read_silhouettes(
        &self,
        view: &View,
        tiles: &[Tile],
        layout: &SilhouetteLayout,
        empty: Vec<usize>,
    ) -> Result<Vec<Silhouette>, RenderError> {
        let mut sils: Vec<Silhouette> = Vec::with_capacity(tiles.len() + empty.len());
        if layout.total > 0 {
            let (rb, _) = self.sil_readback.as_ref().expect("readback ensured above");
            let data = rb
                .slice(..layout.total)
                .get_mapped_range()
                .map_err(map_err)?;
            for (t, (off, row)) in tiles.iter().zip(&layout.blocks) {
                let r = &t.rect;
                let mut d = Vec::with_capacity((r.width * r.height) as usize);
                for y in 0..r.height as usize {
                    let s = &data[*off as usize + y * *row as usize..][..r.width as usize * 4];
                    d.extend(
                        s.chunks_exact(4)
                            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                    );
                }
                sils.push(Silhouette {
                    id: view.instances[t.instance].id,
                    instance: t.instance,
                    rect: *r,
                    depth_mm: d,
                });
            }
            drop(data);
            rb.unmap();
        }
        for i in empty {
            sils.push(Silhouette {
                id: view.instances[i].id,
                instance: i,
                rect: PixelRect::default(),
                depth_mm: Vec::new(),
            });
        }
        sils.sort_by_key(|s| s.instance);
        Ok(sils)
    }
}

fn clear(c: wgpu::Color) -> wgpu::Operations<wgpu::Color> {
    wgpu::Operations {
        load: wgpu::LoadOp::Clear(c),
        store: wgpu::StoreOp::Store,
    }
}

fn zclear() -> Option<wgpu::Operations<f32>> {
    Some(wgpu::Operations {
        load: wgpu::LoadOp::Clear(1.0),
        store: wgpu::StoreOp::Discard,
    })
}

fn map_err(e: wgpu::MapRangeError) -> RenderError {
    RenderError::Readback {
        message: e.to_string(),
    }
}
