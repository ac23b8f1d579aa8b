"""Crop geometry, resampling and heatmap decoding shared by training, export and the reference
dumps. Everything here is stated in the OpenCV/BOP pixel convention: the centre of the top-left
pixel of an image is (0, 0), pixel (u, v) covers [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5].

Crop rule (written verbatim into models/keypoints.yaml, `crop:`):

  box            [x, y, w, h] as BOP's bbox_visib (bop_toolkit calc_2d_bbox: x = min column,
                 y = min row, w = max column - min column, h = max row - min row, all in pixel
                 centres). Box centre c = (x + w/2, y + h/2).
  side           S = 1.25 * max(w, h)                 (image px)
  crop origin    o = c - S/2  (the top-left *corner* of the crop square, image px)
  input scale    s = S / N, N = 128 (image px per crop pixel)
  crop pixel     (i, j) (column i, row j) has its centre at image point
                 (u, v) = (o_x + (i + 0.5) * s, o_y + (j + 0.5) * s)
  heatmap cell   (i, j) of the M x M heatmap (M = 32) has its centre at image point
                 (u, v) = (o_x + (i + 0.5) * S / M, o_y + (j + 0.5) * S / M)
                 = crop point ((i + 0.5) * N / M - 0.5, (j + 0.5) * N / M - 0.5)
  inverse        a heatmap position (hx, hy) (continuous, cell centres at integers) maps to
                 u = o_x + (hx + 0.5) * S / M,  v = o_y + (hy + 0.5) * S / M
  resampling     bilinear on the 8-bit RGB values as float32, taps outside the image read 0
                 (constant-zero border, like cv2.warpAffine BORDER_CONSTANT 0 and
                 grid_sample(padding_mode="zeros")); no rounding of the result.
"""

from __future__ import annotations

import numpy as np

CROP_FACTOR = 1.25


def box_center_size(box):
    """BOP bbox [x, y, w, h] -> (cx, cy, w, h) with the centre convention above."""
    x, y, w, h = (float(b) for b in box)
    return x + 0.5 * w, y + 0.5 * h, w, h


def crop_square(cx, cy, w, h, factor=CROP_FACTOR):
    """Returns (ox, oy, S): crop origin (corner) and side in image px."""
    side = factor * max(w, h)
    return cx - 0.5 * side, cy - 0.5 * side, side


def grid_centres(o, side, n):
    """Image coordinates of the centres of n cells spanning [o, o + side] (one axis)."""
    return o + (np.arange(n, dtype=np.float64) + 0.5) * (side / n)


def image_to_grid(u, o, side, n):
    """Image coordinate -> continuous grid coordinate (cell centres at integers)."""
    return (np.asarray(u, dtype=np.float64) - o) * (n / side) - 0.5


def grid_to_image(g, o, side, n):
    return o + (np.asarray(g, dtype=np.float64) + 0.5) * (side / n)


def _axis_taps(coords, size):
    """Bilinear taps along one axis with zero border: (i0, i1, w0, w1)."""
    f = np.floor(coords)
    i0 = f.astype(np.int64)
    i1 = i0 + 1
    a = (coords - f).astype(np.float32)
    w0 = (1.0 - a) * ((i0 >= 0) & (i0 < size))
    w1 = a * ((i1 >= 0) & (i1 < size))
    return np.clip(i0, 0, size - 1), np.clip(i1, 0, size - 1), w0.astype(np.float32), w1.astype(np.float32)


def resample_crop(image, ox, oy, side, n):
    """Bilinear crop of an HxWxC uint8/float image onto an n x n grid with the mapping above.

    Returns float32 n x n x C in the image's value range (0..255 for uint8), not rounded.
    """
    h, w = image.shape[:2]
    us = grid_centres(ox, side, n)
    vs = grid_centres(oy, side, n)
    x0, x1, wx0, wx1 = _axis_taps(us, w)
    y0, y1, wy0, wy1 = _axis_taps(vs, h)
    img = image.astype(np.float32, copy=False)
    rows0 = img[y0]  # n x W x C
    rows1 = img[y1]
    top = rows0[:, x0] * wx0[None, :, None] + rows0[:, x1] * wx1[None, :, None]
    bot = rows1[:, x0] * wx0[None, :, None] + rows1[:, x1] * wx1[None, :, None]
    return (top * wy0[:, None, None] + bot * wy1[:, None, None]).astype(np.float32)


def project(points_mm, R, t, K):
    """Model points (N x 3, mm) -> image points (N x 2, px) and camera depth (N,)."""
    pc = points_mm @ np.asarray(R).reshape(3, 3).T + np.asarray(t).reshape(1, 3)
    K = np.asarray(K).reshape(3, 3)
    z = pc[:, 2]
    uv = (pc @ K.T)[:, :2] / z[:, None]
    return uv, z


def gaussian_targets(hxy, m, sigma):
    """Heatmap targets (K x m x m) for continuous heatmap positions hxy (K x 2)."""
    g = np.arange(m, dtype=np.float32)
    dx = g[None, :] - hxy[:, 0:1].astype(np.float32)  # K x m
    dy = g[None, :] - hxy[:, 1:2].astype(np.float32)
    ex = np.exp(-0.5 * (dx / sigma) ** 2)
    ey = np.exp(-0.5 * (dy / sigma) ** 2)
    return (ey[:, :, None] * ex[:, None, :]).astype(np.float32)


def decode_heatmaps(hm):
    """Argmax + per-axis log-parabola refinement.

    hm: (..., M, M) array. Returns (pos (..., 2) as (hx, hy) continuous heatmap coordinates,
    peak value (...,)). The refinement fits a parabola to log(max(value, 1e-10)) at the argmax
    and its two neighbours along each axis (exact for a Gaussian peak); the offset is clamped to
    [-0.5, 0.5] and skipped at the border.
    """
    hm = np.asarray(hm, dtype=np.float64)
    shp = hm.shape[:-2]
    m_y, m_x = hm.shape[-2:]
    flat = hm.reshape(-1, m_y * m_x)
    idx = flat.argmax(axis=1)
    peak = flat[np.arange(flat.shape[0]), idx]
    iy, ix = np.divmod(idx, m_x)
    maps = hm.reshape(-1, m_y, m_x)
    k = np.arange(maps.shape[0])
    eps = 1e-10

    def offset(lm, c, lp):
        lm, c, lp = np.log(np.maximum(lm, eps)), np.log(np.maximum(c, eps)), np.log(np.maximum(lp, eps))
        den = lm - 2.0 * c + lp
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(den < 0, 0.5 * (lm - lp) / den, 0.0)
        return np.clip(d, -0.5, 0.5)

    okx = (ix > 0) & (ix < m_x - 1)
    oky = (iy > 0) & (iy < m_y - 1)
    ixm, ixp = np.clip(ix - 1, 0, m_x - 1), np.clip(ix + 1, 0, m_x - 1)
    iym, iyp = np.clip(iy - 1, 0, m_y - 1), np.clip(iy + 1, 0, m_y - 1)
    dx = np.where(okx, offset(maps[k, iy, ixm], peak, maps[k, iy, ixp]), 0.0)
    dy = np.where(oky, offset(maps[k, iym, ix], peak, maps[k, iyp, ix]), 0.0)
    pos = np.stack([ix + dx, iy + dy], axis=1)
    return pos.reshape(shp + (2,)), peak.reshape(shp)


def _gaussian_kernel_1d(sigma):
    r = int(np.ceil(3.0 * sigma))
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def modulate_heatmaps(hm, sigma):
    """DARK's distribution modulation: a separable Gaussian blur (zero border) of each channel,
    rescaled so that its maximum equals the channel's original maximum.

    hm: (..., M, M). Returns float64 of the same shape.
    """
    hm = np.asarray(hm, dtype=np.float64)
    k = _gaussian_kernel_1d(sigma)
    r = len(k) // 2
    m_y, m_x = hm.shape[-2:]
    maps = np.maximum(hm.reshape(-1, m_y, m_x), 0.0)
    pad = np.pad(maps, ((0, 0), (r, r), (r, r)))
    rows = sum(k[i] * pad[:, :, i:i + m_x] for i in range(len(k)))  # (n, m_y + 2r, m_x)
    blur = sum(k[i] * rows[:, i:i + m_y, :] for i in range(len(k)))  # (n, m_y, m_x)
    top = maps.reshape(len(maps), -1).max(axis=1)
    bmax = blur.reshape(len(blur), -1).max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(bmax > 0, top / bmax, 0.0)
    return (blur * scale[:, None, None]).reshape(hm.shape)


def decode_heatmaps_dark(hm, sigma, step=1):
    """Distribution-aware decoding (DARK, Zhang et al. 2020): modulate the heatmap
    (`modulate_heatmaps`), then a second-order Taylor expansion of its log at the argmax of the
    original channel, offset = -H^-1 g (full 2x2 Hessian). `step` is the spacing of the second
    differences (DARK's code uses 2; 1 is the plain 3x3 stencil). The offset is clamped to
    +-1 cell per axis, skipped at the border (within `step` cells) and where H is not negative
    definite. Confidence = the original channel's peak.

    Returns (pos (..., 2) as (hx, hy), peak (...,)) like `decode_heatmaps`.
    """
    hm = np.asarray(hm, dtype=np.float64)
    shp = hm.shape[:-2]
    m_y, m_x = hm.shape[-2:]
    maps = hm.reshape(-1, m_y, m_x)
    n = maps.shape[0]
    flat = maps.reshape(n, -1)
    idx = flat.argmax(axis=1)
    peak = flat[np.arange(n), idx]
    iy, ix = np.divmod(idx, m_x)
    lg = np.log(np.maximum(modulate_heatmaps(maps, sigma), 1e-10))
    k = np.arange(n)
    s = step
    ok = (ix >= s) & (ix < m_x - s) & (iy >= s) & (iy < m_y - s)
    cx = lambda d: np.clip(ix + d, 0, m_x - 1)  # noqa: E731
    cy = lambda d: np.clip(iy + d, 0, m_y - 1)  # noqa: E731
    c = lg[k, iy, ix]
    gx = 0.5 * (lg[k, iy, cx(1)] - lg[k, iy, cx(-1)])
    gy = 0.5 * (lg[k, cy(1), ix] - lg[k, cy(-1), ix])
    hxx = (lg[k, iy, cx(s)] - 2 * c + lg[k, iy, cx(-s)]) / (s * s)
    hyy = (lg[k, cy(s), ix] - 2 * c + lg[k, cy(-s), ix]) / (s * s)
    hxy = 0.25 * (lg[k, cy(1), cx(1)] - lg[k, cy(-1), cx(1)] - lg[k, cy(1), cx(-1)] + lg[k, cy(-1), cx(-1)])
    det = hxx * hyy - hxy * hxy
    ok &= (hxx < 0) & (det > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        dx = np.where(ok, -(hyy * gx - hxy * gy) / det, 0.0)
        dy = np.where(ok, -(hxx * gy - hxy * gx) / det, 0.0)
    dx, dy = np.clip(dx, -1.0, 1.0), np.clip(dy, -1.0, 1.0)
    pos = np.stack([ix + dx, iy + dy], axis=1)
    return pos.reshape(shp + (2,)), peak.reshape(shp)


def decode_heatmaps_local_mean(hm, radius=1):
    """Argmax, then the value-weighted mean position of the (2r+1)^2 window around it (values
    below zero count as zero; the window is cut at the border). Confidence = the peak."""
    hm = np.asarray(hm, dtype=np.float64)
    shp = hm.shape[:-2]
    m_y, m_x = hm.shape[-2:]
    maps = np.maximum(hm.reshape(-1, m_y, m_x), 0.0)
    n = maps.shape[0]
    idx = hm.reshape(n, -1).argmax(axis=1)
    peak = hm.reshape(n, -1)[np.arange(n), idx]
    iy, ix = np.divmod(idx, m_x)
    pos = np.zeros((n, 2))
    for j in range(n):
        y0, y1 = max(0, iy[j] - radius), min(m_y, iy[j] + radius + 1)
        x0, x1 = max(0, ix[j] - radius), min(m_x, ix[j] + radius + 1)
        w = maps[j, y0:y1, x0:x1]
        tot = w.sum()
        if tot <= 0:
            pos[j] = (ix[j], iy[j])
            continue
        gy, gx = np.mgrid[y0:y1, x0:x1]
        pos[j] = ((w * gx).sum() / tot, (w * gy).sum() / tot)
    return pos.reshape(shp + (2,)), peak.reshape(shp)


def decode_heatmaps_modulated(hm, sigma):
    """The card's `modulated_log_parabola` rule: `decode_heatmaps` on the DARK-modulated map
    (`modulate_heatmaps`: blur of `sigma` cells), confidence = the raw channel's maximum."""
    hm = np.asarray(hm, dtype=np.float64)
    pos, _ = decode_heatmaps(modulate_heatmaps(hm, sigma))
    return pos, hm.reshape(hm.shape[:-2] + (-1,)).max(axis=-1)


def decode_heatmaps_offsets(hm, off, radius=2.0):
    """The card's `offsets` rule: the argmax cell of each channel plus the offset head's vector
    at that cell, clamped to +-`radius` cells per axis; confidence = the channel's maximum.

    hm: (..., M, M); off: (..., 2, M, M), (dx, dy) in cells from the cell centre to the keypoint.
    Returns (pos (..., 2) as (hx, hy) continuous heatmap coordinates, peak (...,))."""
    hm = np.asarray(hm, dtype=np.float64)
    off = np.asarray(off, dtype=np.float64)
    shp = hm.shape[:-2]
    m_y, m_x = hm.shape[-2:]
    flat = hm.reshape(-1, m_y * m_x)
    idx = flat.argmax(axis=1)
    iy, ix = np.divmod(idx, m_x)
    o = off.reshape(-1, 2, m_y, m_x)
    k = np.arange(o.shape[0])
    dx = np.clip(o[k, 0, iy, ix], -radius, radius)
    dy = np.clip(o[k, 1, iy, ix], -radius, radius)
    pos = np.stack([ix + dx, iy + dy], axis=1)
    return pos.reshape(shp + (2,)), flat[k, idx].reshape(shp)


def offset_targets(hxy, m, radius):
    """Offset-head targets for continuous heatmap positions hxy (K x 2): the vector from every
    cell centre to the keypoint (K x 2 x m x m, cells) and the supervised cells (K x m x m
    bool: within `radius` cells of the keypoint)."""
    g = np.arange(m, dtype=np.float64)
    tx = np.broadcast_to(hxy[:, 0, None, None] - g[None, None, :], (len(hxy), m, m))
    ty = np.broadcast_to(hxy[:, 1, None, None] - g[None, :, None], (len(hxy), m, m))
    return np.stack([tx, ty], axis=1), tx ** 2 + ty ** 2 <= radius ** 2


def decode_by_rule(hm, decoding=None, offsets=None):
    """Decodes by a card's `output.decoding` (None or absent: the per-axis log-parabola);
    `offsets` (..., 2, M, M): the offset head's output, which the `offsets` rule reads."""
    rule = (decoding or {}).get("rule", "log_parabola")
    if rule == "offsets":
        return decode_heatmaps_offsets(hm, offsets, radius=float(decoding["radius_cells"]))
    if rule == "log_parabola":
        return decode_heatmaps(hm)
    if rule == "modulated_log_parabola":
        return decode_heatmaps_modulated(hm, float(decoding["sigma_cells"]))
    raise ValueError(f"unknown decoding rule {rule!r}")
