"""Numerical checks of the crop mapping, the resampler, the decoder and the mask head's
flat-background augmentation (run: python train/test_geometry.py)."""
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import geometry as geo  # noqa: E402


def test_resample_matches_grid_sample_and_mapping():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, size=(48, 64, 3)).astype(np.uint8)
    for (ox, oy, side, n) in [(-7.3, 5.1, 40.0, 32), (20.25, -3.5, 60.7, 128), (0.0, 0.0, 64.0, 64)]:
        ours = geo.resample_crop(img, ox, oy, side, n)
        # grid_sample(align_corners=False): normalised x = (2u + 1) / W - 1 for image point u
        us = geo.grid_centres(ox, side, n)
        vs = geo.grid_centres(oy, side, n)
        gx = (2 * us + 1) / img.shape[1] - 1
        gy = (2 * vs + 1) / img.shape[0] - 1
        grid = torch.from_numpy(np.stack(np.meshgrid(gx, gy), -1)[None]).double()
        t = torch.from_numpy(img.astype(np.float64)).permute(2, 0, 1)[None]
        ref = F.grid_sample(t, grid, mode="bilinear", padding_mode="zeros", align_corners=False)[0].permute(1, 2, 0).numpy()
        assert np.abs(ours - ref).max() < 1e-3, np.abs(ours - ref).max()
    # identity crop: o = (-0.5, -0.5), side = W -> pixel centres coincide, values exact
    sq = img[:48, :48]
    same = geo.resample_crop(sq, -0.5, -0.5, 48.0, 48)
    assert np.array_equal(same, sq.astype(np.float32))
    # a linear ramp image is reproduced exactly inside: value = u at pixel (u, v)
    ramp = np.tile(np.arange(100, dtype=np.float32)[None, :, None], (100, 1, 3))
    c = geo.resample_crop(ramp, 10.3, 20.0, 50.0, 20)
    assert np.allclose(c[:, :, 0], geo.grid_centres(10.3, 50.0, 20)[None, :], atol=1e-4)


def test_heatmap_mapping_roundtrip():
    ox, oy, side, m = 101.7, 55.2, 143.75, 32
    u = np.array([ox + 0.5 * side / m, ox + side - 0.5 * side / m, 200.0])
    h = geo.image_to_grid(u, ox, side, m)
    assert np.allclose(h[:2], [0, m - 1])
    assert np.allclose(geo.grid_to_image(h, ox, side, m), u)
    # cell centre via input pixels: cell i centre = input pixel (i + 0.5) * N / M - 0.5
    n = 128
    i = np.arange(m)
    via_input = geo.grid_to_image((i + 0.5) * n / m - 0.5, ox, side, n)
    assert np.allclose(via_input, geo.grid_to_image(i, ox, side, m))


def test_decode_subpixel():
    rng = np.random.default_rng(1)
    for _ in range(200):
        p = rng.uniform(2, 29, size=(1, 2))
        hm = geo.gaussian_targets(p, 32, 1.25) * 0.8
        pos, peak = geo.decode_heatmaps(hm)
        assert np.abs(pos[0] - p[0]).max() < 1e-3, (pos, p)
        assert 0.5 < peak[0] <= 0.8 + 1e-6


def test_target_decode_roundtrip_in_image_px():
    """Image keypoint -> heatmap target -> decode -> image point, through a detector-noise crop."""
    import data as D
    rng = np.random.default_rng(2)
    for _ in range(100):
        box = [rng.uniform(0, 500), rng.uniform(0, 350), rng.uniform(20, 200), rng.uniform(20, 200)]
        cx, cy, w, h = D.jitter_box(box, rng)
        ox, oy, side = geo.crop_square(cx, cy, w, h)
        uv = np.stack([rng.uniform(ox + 0.1 * side, ox + 0.9 * side, 5), rng.uniform(oy + 0.1 * side, oy + 0.9 * side, 5)], 1)
        hxy = np.stack([geo.image_to_grid(uv[:, 0], ox, side, 32), geo.image_to_grid(uv[:, 1], oy, side, 32)], 1)
        pos, _ = geo.decode_heatmaps(geo.gaussian_targets(hxy, 32, 1.25))
        back = np.stack([geo.grid_to_image(pos[:, 0], ox, side, 32), geo.grid_to_image(pos[:, 1], oy, side, 32)], 1)
        assert np.abs(back - uv).max() < 1e-3 * side / 32 + 1e-6, np.abs(back - uv).max()


def test_dark_decode_subpixel():
    """DARK (both stencils) recovers a sampled Gaussian's centre, also off the grid's axes and
    with a second, weaker peak elsewhere in the map; local mean is biased towards the cell."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        hxy = rng.uniform(3.0, 28.0, (1, 2))
        hm = geo.gaussian_targets(hxy, 32, 1.25)
        far = (hxy + 12.0) % 26.0 + 3.0
        hm = np.maximum(hm, 0.3 * geo.gaussian_targets(far, 32, 1.25))
        for step in (1, 2):
            pos, peak = geo.decode_heatmaps_dark(hm, 1.25, step)
            assert np.abs(pos - hxy).max() < 0.03, (step, pos, hxy)
            assert abs(peak[0] - hm.max()) < 1e-6
    blur = geo.modulate_heatmaps(hm, 1.25)
    assert abs(blur.max() - hm.max()) < 1e-9 and blur.shape == hm.shape


def test_offset_targets_decode_exactly():
    # a keypoint at (10.3, 7.8) cells: its Gaussian's argmax cell is (10, 8); the target offset
    # there is (0.3, -0.2), and decoding the targets returns the keypoint to float precision
    hxy = np.array([[10.3, 7.8], [0.2, 31.4]])
    hm = geo.gaussian_targets(hxy, 32, 1.25)
    off, near = geo.offset_targets(hxy, 32, 2.0)
    assert off.shape == (2, 2, 32, 32) and near.shape == (2, 32, 32)
    assert np.allclose(off[0, :, 8, 10], [0.3, -0.2])
    assert near[0, 8, 10] and not near[0, 8, 13] and near[0].sum() == 13
    pos, peak = geo.decode_heatmaps_offsets(hm, off)
    assert np.abs(pos - hxy).max() < 1e-6, pos
    assert np.allclose(peak, hm.reshape(2, -1).max(axis=1))
    # a wild offset is clamped to the supervised radius
    bad = off.copy()
    bad[0, 0, 8, 10] = 9.0
    pos, _ = geo.decode_heatmaps_offsets(hm, bad)
    assert abs(pos[0, 0] - 12.0) < 1e-9


def test_offset_loss_zero_on_targets():
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from train import offset_l1
    hxy = np.array([[10.3, 7.8], [0.2, 31.4]], np.float32)
    off, _ = geo.offset_targets(hxy, 32, 2.0)
    C = 5  # channels 3 and 1 of a 5-channel network, one padded slot
    pred = torch.zeros(1, 2 * C, 32, 32)
    pred[0, 6:8] = torch.from_numpy(off[0])
    pred[0, 2:4] = torch.from_numpy(off[1])
    pos = torch.from_numpy(np.concatenate([hxy, np.zeros((1, 2), np.float32)])[None])
    chan = torch.tensor([[3, 1, -1]])
    assert float(offset_l1(pred, pos, chan, 2.0)) < 1e-6
    # all-zero predictions: the mean |dx| + |dy| over the supervised cells
    w = geo.offset_targets(hxy, 32, 2.0)[1]
    want = (np.abs(off).sum(axis=1) * w).sum() / w.sum()
    assert abs(float(offset_l1(torch.zeros(1, 2 * C, 32, 32), pos, chan, 2.0)) - want) < 1e-5


def test_symmetric_twins_and_nearest_twin():
    """A half-turn about the model z axis maps keypoint (x, y, z) to (-x, -y, z): the twin's
    projections are those of the mirrored keypoints; the loss picks the twin a prediction drawn
    from, and the ground truth for an object without symmetries."""
    import data as D
    from train import nearest_twins
    half_turn = [-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    assert D.discrete_symmetries({"symmetries_discrete": [np.eye(4).ravel().tolist()]}) == ()
    (rs, ts), = D.discrete_symmetries({"symmetries_discrete": [half_turn]})
    kp = np.array([[30.0, 0.0, 10.0], [0.0, -20.0, 0.0], [10.0, 10.0, -5.0]])
    sym = D.ObjectSpec(6, "box", kp, 0, 80.0, ((rs, ts),))
    plain = D.ObjectSpec(1, "can", kp, 3, 80.0)
    maker = D.CropMaker([sym, plain], 6, 128, 32, 1.25)
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # 90° about the optical axis
    t = np.array([10.0, -5.0, 600.0])
    inst = D.Instance("", 0, 0, 0, 6, R, t, K, (300, 220, 40, 40), 1.0)
    gt, twin = maker.twin_uvs(inst)
    want, _ = geo.project(kp * np.array([-1.0, -1.0, 1.0]), R, t, K)
    assert np.allclose(twin, want) and not np.allclose(gt, twin)
    assert len(maker.twin_uvs(D.Instance("", 0, 0, 0, 1, R, t, K, (0, 0, 9, 9), 1.0))) == 1
    # targets of both twins; a prediction equal to the twin's targets picks the twin
    hxy = [np.stack([geo.image_to_grid(uv[:, 0], 300.0, 40.0, 32), geo.image_to_grid(uv[:, 1], 220.0, 40.0, 32)], 1)
           for uv in (gt, twin)]
    tg = np.stack([geo.gaussian_targets(h, 32, 1.25) for h in hxy]).astype(np.float32)
    g = torch.from_numpy(np.stack([tg, tg[[0, 0]]]))  # sample 0: symmetric; 1: its GT twice
    pos = torch.from_numpy(np.stack([np.stack(hxy), np.stack([hxy[0], hxy[0]])]).astype(np.float32))
    chan = torch.tensor([[0, 1, 2], [3, 4, 5]])
    pred, _ = D.expand_targets(torch.stack([g[0, 1], g[1, 0]]), chan, 6)
    gs, ps, share = nearest_twins(pred, g, pos, chan, 6, fg_weight=10.0)
    assert torch.equal(gs[0], g[0, 1]) and torch.equal(gs[1], g[1, 0]) and torch.equal(ps[0], pos[0, 1])
    assert share == 0.5


def test_flat_background_keeps_every_object_and_flattens_the_rest():
    import tempfile
    from types import SimpleNamespace

    from PIL import Image
    import train_mask as TM

    n = 16
    with tempfile.TemporaryDirectory() as d:
        os.makedirs(os.path.join(d, "mask_visib"))
        a = np.zeros((n, n), np.uint8)
        a[2:6, 3:9] = 255  # the crop's own instance
        b = np.zeros((n, n), np.uint8)
        b[10:14, 10:15] = 255  # another object in the same image
        c = np.full((n, n), 255, np.uint8)  # an instance of another image: ignored
        for name, m in (("000003_000000.png", a), ("000003_000001.png", b), ("000004_000000.png", c)):
            Image.fromarray(m).save(os.path.join(d, "mask_visib", name))
        inst = SimpleNamespace(scene_dir=d, im_id=3)
        crop = np.random.default_rng(0).uniform(0, 255, (n, n, 3)).astype(np.float32)
        # pixel centres are at integers: the identity crop starts at -0.5
        out = TM.flat_background(crop, inst, SimpleNamespace(N=n), -0.5, -0.5, float(n), np.random.default_rng(1))
    fg = (a > 0) | (b > 0)
    assert np.allclose(out[fg], crop[fg], atol=1e-3)
    bg = out[~fg]
    assert np.allclose(bg, bg[0], atol=1e-3) and not np.allclose(crop[~fg], bg[0], atol=1.0)


if __name__ == "__main__":
    test_resample_matches_grid_sample_and_mapping()
    test_heatmap_mapping_roundtrip()
    test_decode_subpixel()
    test_target_decode_roundtrip_in_image_px()
    test_dark_decode_subpixel()
    test_offset_targets_decode_exactly()
    test_offset_loss_zero_on_targets()
    test_symmetric_twins_and_nearest_twin()
    test_flat_background_keeps_every_object_and_flattens_the_rest()
    print("geometry tests passed")
