//! A contact sheet of a generated split: a grid of images read back through the BOP reader,
//! every other one with its masks drawn (visible part tinted, full silhouette outlined).

use std::io::BufWriter;
use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ImageEncoder, Rgb, RgbImage};

use crate::bop::{BopDataset, BopError, ReadOptions};

const PALETTE: [[u8; 3]; 8] = [
    [230, 25, 75],
    [60, 180, 75],
    [255, 225, 25],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 240, 240],
    [240, 50, 230],
];

/// Writes a `cols × rows` sheet of `count` images spread evenly over the split, each shrunk to
/// 224 × 168 (area average). Odd tiles show masks: `mask_visib` tinted, `mask` outlined.
///
/// # Errors
/// Reader errors ([`BopError`]) or an unwritable output.
pub fn contact_sheet(root: &Path, split: &str, out: &Path, count: usize) -> Result<(), BopError> {
    let ds = BopDataset::open(root, split)?;
    // Image `k % per_scene` of evenly spaced scenes (each pick decodes one frame only).
    let scenes = ds.scene_ids().to_vec();
    let count = count.max(1);
    let mut picks = Vec::with_capacity(count);
    for k in 0..count {
        let Some(&scene) = scenes.get(k * scenes.len() / count) else {
            break;
        };
        let ann = ds.scene(scene)?;
        let ims: Vec<u32> = ann.camera.keys().copied().collect();
        if let Some(&im) = ims.get((k * 7) % ims.len().max(1)) {
            picks.push((scene, im));
        }
    }
    let count = picks.len().max(1);
    let (tw, th) = (224u32, 168u32);
    let cols = 4u32;
    let rows = (count as u32).div_ceil(cols);
    let mut sheet = RgbImage::from_pixel(
        cols * tw + (cols + 1) * 4,
        rows * th + (rows + 1) * 4,
        Rgb([255; 3]),
    );
    for (k, &(scene, im)) in picks.iter().enumerate() {
        let mut frames = ds.frames(ReadOptions {
            masks: true,
            scenes: Some(vec![scene]),
            ..Default::default()
        });
        let Some(f) = frames.find(|f| f.as_ref().map_or(true, |f| f.im_id == im)) else {
            continue;
        };
        let f = f?;
        let mut img = f.image.clone();
        if k % 2 == 1 {
            for (j, inst) in f.instances.iter().enumerate() {
                let c = PALETTE[(inst.obj_id as usize + j) % PALETTE.len()];
                if let (Some(m), Some(mv)) = (&inst.mask, &inst.mask_visib) {
                    for (x, y, p) in img.enumerate_pixels_mut() {
                        if mv.get_pixel(x, y)[0] > 0 {
                            for ch in 0..3 {
                                p[ch] = ((u16::from(p[ch]) + u16::from(c[ch])) / 2) as u8;
                            }
                        }
                        let inside = m.get_pixel(x, y)[0] > 0;
                        let edge = inside
                            && (x == 0
                                || y == 0
                                || x + 1 == m.width()
                                || y + 1 == m.height()
                                || m.get_pixel(x - 1, y)[0] == 0
                                || m.get_pixel(x + 1, y)[0] == 0
                                || m.get_pixel(x, y - 1)[0] == 0
                                || m.get_pixel(x, y + 1)[0] == 0);
                        if edge {
                            *p = Rgb(c);
                        }
                    }
                }
            }
        }
        let (gx, gy) = (k as u32 % cols, k as u32 / cols);
        let (ox, oy) = (4 + gx * (tw + 4), 4 + gy * (th + 4));
        // Area average: output pixel (x, y) is the mean of the source block it covers.
        let (sw, sh) = (img.width(), img.height());
        for y in 0..th {
            let (y0, y1) = (y * sh / th, ((y + 1) * sh / th).max(y * sh / th + 1));
            for x in 0..tw {
                let (x0, x1) = (x * sw / tw, ((x + 1) * sw / tw).max(x * sw / tw + 1));
                let mut acc = [0u32; 3];
                for sy in y0..y1.min(sh) {
                    for sx in x0..x1.min(sw) {
                        let p = img.get_pixel(sx, sy);
                        for ch in 0..3 {
                            acc[ch] += u32::from(p[ch]);
                        }
                    }
                }
                let n = ((y1 - y0) * (x1 - x0)).max(1);
                sheet.put_pixel(ox + x, oy + y, Rgb(acc.map(|a| ((a + n / 2) / n) as u8)));
            }
        }
    }
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir).map_err(|source| BopError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let file = std::fs::File::create(out).map_err(|source| BopError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    PngEncoder::new_with_quality(
        BufWriter::new(file),
        CompressionType::Best,
        FilterType::Adaptive,
    )
    .write_image(
        sheet.as_raw(),
        sheet.width(),
        sheet.height(),
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| BopError::ImageEncode {
        path: out.to_path_buf(),
        reason: e.to_string(),
    })
}
