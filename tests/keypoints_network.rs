//! The keypoint network through ort against independent peers (on the tiny fixture model): Python onnxruntime gives the
//! same heatmaps for the same input (≤ 1e-4), the Rust crop equals a numpy implementation of the
//! card's mapping, and bad input (unknown object, boxes without area or off the image, a model
//! that does not match its card, a missing model) is a clear error, never a panic.

mod common;

use std::path::PathBuf;

use metapose::keypoints::{
    CropRequest, CropWindow, Decoder, Decoding, KeypointModel, KeypointNetwork, ModelCard,
    NetworkError, RgbView,
};
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};

/// The test fixture: a tiny random-weight model with the real model's interface and card
/// (`tests/fixtures/keypoints/make_tiny_model.py`), so these tests do not depend on the trained
/// network.
fn fixture_dir() -> PathBuf {
    common::repo().join("tests/fixtures/keypoints")
}

fn card() -> PathBuf {
    fixture_dir().join("tiny.yaml")
}

fn network() -> KeypointNetwork {
    KeypointNetwork::load(&card(), 2).expect("the fixture card and model load")
}

#[test]
fn ort_heatmaps_equal_python_onnxruntime() {
    let mut net = network();
    let (h, w) = (net.card().input.height, net.card().input.width);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
    let batch = 3;
    let input: Vec<f32> = (0..batch * 3 * h * w)
        .map(|_| rng.random::<f32>() * 4.0 - 2.0)
        .collect();
    let ours = net.run_raw(&input, batch).unwrap();
    let req = json!({"shape": [batch, 3, h, w], "data": input});
    let model = fixture_dir().join(&net.card().model);
    let out: Value = serde_json::from_str(&common::python_peer(
        "onnx_peer.py",
        &["heatmaps", model.to_str().unwrap()],
        req.to_string().as_bytes(),
    ))
    .unwrap();
    let theirs: Vec<f64> = out["data"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(ours.len(), theirs.len());
    let max = ours
        .iter()
        .zip(&theirs)
        .map(|(a, b)| (f64::from(*a) - b).abs())
        .fold(0.0, f64::max);
    println!(
        "max |ort − onnxruntime (Python)| over {} heatmap values: {max:.2e}",
        ours.len()
    );
    assert!(max <= 1e-4, "heatmaps differ by {max}");
}

/// The crop window of box `b` (image px) and the network input the card's crop rule makes of
/// it (3 × N × N, normalised).
fn card_input(view: &RgbView<'_>, c: &ModelCard, b: [f64; 4]) -> (CropWindow, Vec<f32>) {
    let n = c.input.width;
    let win = CropWindow::from_box(b, c.crop.factor, view.width, view.height).unwrap();
    let mut input = vec![0.0f32; 3 * n * n];
    metapose::keypoints::crop::resample_normalised(
        view,
        &win,
        n,
        c.input.mean,
        c.input.std,
        &mut input,
    );
    (win, input)
}

#[test]
fn crop_equals_numpy_implementation_of_the_card_mapping() {
    let net = network();
    let c = net.card().clone();
    let n = c.input.width;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(4);
    let (iw, ih) = (64usize, 48usize);
    let data: Vec<u8> = (0..iw * ih * 3).map(|_| rng.random()).collect();
    let image: Vec<Vec<[u8; 3]>> = (0..ih)
        .map(|y| {
            (0..iw)
                .map(|x| {
                    let o = 3 * (y * iw + x);
                    [data[o], data[o + 1], data[o + 2]]
                })
                .collect()
        })
        .collect();
    // A box inside, one cut by the left edge, one tiny.
    for b in [
        [10.3, 8.7, 30.0, 20.5],
        [-12.0, 5.0, 25.0, 30.0],
        [40.0, 30.0, 3.0, 2.0],
    ] {
        let view = RgbView {
            width: iw,
            height: ih,
            stride: 3 * iw,
            data: &data,
        };
        let (_, ours) = card_input(&view, &c, b);
        let req = json!({"image": image, "box": b, "factor": c.crop.factor, "n": n, "mean": c.input.mean, "std": c.input.std});
        let out: Value = serde_json::from_str(&common::python_peer(
            "onnx_peer.py",
            &["crop"],
            req.to_string().as_bytes(),
        ))
        .unwrap();
        let max = ours
            .iter()
            .zip(out["data"].as_array().unwrap())
            .map(|(a, b)| (f64::from(*a) - b.as_f64().unwrap()).abs())
            .fold(0.0, f64::max);
        assert!(max <= 1e-4, "box {b:?}: crop differs by {max}");
    }
}

#[test]
fn bad_input_is_an_error() {
    let mut net = network();
    assert!(matches!(
        net.object_index("no-such-object"),
        Err(NetworkError::UnknownObject { .. })
    ));
    let data = vec![0u8; 64 * 48 * 3];
    let view = RgbView {
        width: 64,
        height: 48,
        stride: 192,
        data: &data,
    };
    let zero = [CropRequest {
        object: 0,
        bbox_px: [10.0, 10.0, 0.0, 0.0],
    }];
    assert!(matches!(
        net.predict(&view, &zero),
        Err(NetworkError::Crop(_))
    ));
    let off = [CropRequest {
        object: 0,
        bbox_px: [500.0, 10.0, 20.0, 20.0],
    }];
    assert!(matches!(
        net.predict(&view, &off),
        Err(NetworkError::Crop(_))
    ));
    let short = RgbView {
        width: 64,
        height: 48,
        stride: 192,
        data: &data[..100],
    };
    let ok = [CropRequest {
        object: 0,
        bbox_px: [10.0, 10.0, 20.0, 20.0],
    }];
    assert!(matches!(
        net.predict(&short, &ok),
        Err(NetworkError::Crop(_))
    ));
    let bad_index = [CropRequest {
        object: 99,
        bbox_px: [10.0, 10.0, 20.0, 20.0],
    }];
    assert!(matches!(
        net.predict(&view, &bad_index),
        Err(NetworkError::UnknownObject { .. })
    ));
    // And a good crop still works afterwards.
    let preds = net.predict(&view, &ok).unwrap();
    assert_eq!(
        preds[0].keypoints_px.len(),
        net.card().objects[0].channel_count
    );
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("metapose-kp-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn model_that_does_not_match_its_card_is_rejected() {
    let dir = temp_dir("mismatch");
    let text = std::fs::read_to_string(card()).unwrap();
    let model_name = network().card().model.clone();
    std::fs::copy(fixture_dir().join(&model_name), dir.join(&model_name)).unwrap();
    // Claim one channel more than the model has (and give the extra channel to no object).
    let channels = network().card().output.channels;
    let bad = text.replacen(
        &format!("channels: {channels}"),
        &format!("channels: {}", channels + 1),
        1,
    );
    assert_ne!(bad, text, "the card has an output channel count to change");
    std::fs::write(dir.join("keypoints.yaml"), bad).unwrap();
    let err = KeypointNetwork::load(&dir.join("keypoints.yaml"), 1).unwrap_err();
    assert!(matches!(err, NetworkError::Mismatch { .. }), "{err}");
    // An offset output the model does not have (the tiny model has only heatmaps).
    let bad = text.replacen(
        "width: 32}",
        "width: 32, offsets: {name: offsets}, decoding: {rule: offsets, radius_cells: 2}}",
        1,
    );
    assert_ne!(bad, text, "the card's output ends with its width");
    std::fs::write(dir.join("keypoints.yaml"), bad).unwrap();
    let err = KeypointNetwork::load(&dir.join("keypoints.yaml"), 1).unwrap_err();
    assert!(
        matches!(err, NetworkError::Mismatch { .. }) && err.to_string().contains("offset"),
        "{err}"
    );
    // A card whose model file is missing.
    std::fs::remove_file(dir.join(&model_name)).unwrap();
    std::fs::write(dir.join("keypoints.yaml"), &text).unwrap();
    let err = KeypointNetwork::load(&dir.join("keypoints.yaml"), 1).unwrap_err();
    assert!(matches!(err, NetworkError::MissingModel { .. }), "{err}");
    assert!(err.to_string().contains(&model_name));
    // A card that is not one.
    std::fs::write(dir.join("keypoints.yaml"), "input: 3\n").unwrap();
    let err = KeypointNetwork::load(&dir.join("keypoints.yaml"), 1).unwrap_err();
    assert!(err.to_string().contains("keypoints.yaml"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The shipped, trained network (`models/keypoints.onnx`) on a real crop of the testbed: Rust
/// (crop + ort + decode) gives the keypoints that Python (numpy crop + onnxruntime + decode,
/// `train/reference_heatmaps.py`) wrote into `tests/fixtures/keypoints_model/meta.json`.
#[test]
fn trained_model_gives_pythons_keypoints_on_a_real_crop() {
    let fixture = common::repo().join("tests/fixtures/keypoints_model");
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture.join("meta.json")).unwrap()).unwrap();
    let model = common::repo().join("models/keypoints.onnx");
    assert!(model.exists(), "models/keypoints.onnx is committed");
    let sha = sha256_hex_of(&model);
    assert_eq!(
        meta["model_sha256"].as_str().unwrap(),
        sha,
        "fixture made from another model: rerun train/finish.sh"
    );
    let mut net = KeypointNetwork::load(&common::repo().join("models/keypoints.yaml"), 2).unwrap();
    let img = image::open(fixture.join("source.png")).unwrap().to_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let view = RgbView {
        width: w,
        height: h,
        stride: 3 * w,
        data: img.as_raw(),
    };
    let b: Vec<f64> = meta["box"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let object = net.object_index(meta["name"].as_str().unwrap()).unwrap();
    let pred = net
        .predict(
            &view,
            &[CropRequest {
                object,
                bbox_px: [b[0], b[1], b[2], b[3]],
            }],
        )
        .unwrap()
        .remove(0);
    let want = meta["keypoints_uvs"].as_array().unwrap();
    assert_eq!(want.len(), pred.keypoints_px.len());
    let (mut dpx, mut ds) = (0.0f64, 0.0f64);
    for ((p, s), w) in pred.keypoints_px.iter().zip(&pred.confidences).zip(want) {
        let w: Vec<f64> = w
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        dpx = dpx.max((p.x - w[0]).abs()).max((p.y - w[1]).abs());
        ds = ds.max((s - w[2]).abs());
    }
    println!("trained model, real crop: max keypoint difference {dpx:.2e} px, confidence {ds:.2e}");
    assert!(
        dpx <= 1e-3 && ds <= 1e-4,
        "Rust and Python disagree: {dpx} px, {ds}"
    );
}

/// A little-endian float32, C-order `.npy` file (format 1.0 or 2.0): its values.
fn read_npy_f32(path: &std::path::Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(
        &bytes[..6],
        b"\x93NUMPY",
        "{} is not an npy file",
        path.display()
    );
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        _ => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
    };
    let header = std::str::from_utf8(&bytes[start..start + len]).unwrap();
    assert!(
        header.contains("'<f4'") && header.contains("'fortran_order': False"),
        "{header}"
    );
    bytes[start + len..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// The modulated (DARK) rule decodes the trained network's real heatmaps of the fixture crop
/// exactly as `train/geometry.py::decode_heatmaps_modulated` does, and the log-parabola as
/// `decode_heatmaps` does.
#[test]
fn decoders_give_pythons_positions_on_real_heatmaps() {
    let fixture = common::repo().join("tests/fixtures/keypoints_model");
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture.join("meta.json")).unwrap()).unwrap();
    let hm = read_npy_f32(&fixture.join("heatmaps_ref.npy"));
    let shape: Vec<usize> = meta["heatmaps_shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(hm.len(), shape.iter().product::<usize>());
    let (m_h, m_w) = (shape[2], shape[3]);
    let start = meta["channel_start"].as_u64().unwrap() as usize;
    let count = meta["channel_count"].as_u64().unwrap() as usize;
    let sigma = meta["modulated_sigma_cells"].as_f64().unwrap();
    for (rule, key) in [
        (Decoding::LogParabola, "keypoints_heatmap_xy"),
        (
            Decoding::ModulatedLogParabola { sigma_cells: sigma },
            "keypoints_heatmap_xy_modulated",
        ),
    ] {
        let mut decoder = Decoder::new(rule);
        let want = meta[key].as_array().unwrap();
        assert_eq!(want.len(), count);
        let mut worst = 0.0f64;
        for (k, w) in want.iter().enumerate() {
            let off = (start + k) * m_h * m_w;
            let p = decoder.decode(&hm[off..off + m_h * m_w], m_w, m_h);
            worst = worst
                .max((p.position.x - w[0].as_f64().unwrap()).abs())
                .max((p.position.y - w[1].as_f64().unwrap()).abs());
        }
        println!("{rule:?}: max |Rust − Python| {worst:.2e} cells over {count} keypoints");
        assert!(worst <= 1e-9, "{rule:?}: {worst} cells");
    }
}

/// SHA-256 of a file, by Python's hashlib (the same digest the fixture recorded).
fn sha256_hex_of(path: &std::path::Path) -> String {
    let out = std::process::Command::new(common::python())
        .args([
            "-c",
            "import hashlib,sys; print(hashlib.sha256(open(sys.argv[1],'rb').read()).hexdigest())",
        ])
        .arg(path)
        .output()
        .expect("python runs");
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

#[test]
fn shipped_card_carries_each_objects_model_box() {
    // The trained network's card gives every object's bounding box (the Detection3D box of the
    // outputs) exactly as BOP models_info.json has it.
    let card = metapose::keypoints::ModelCard::load(&common::repo().join("models/keypoints.yaml"))
        .expect("shipped card loads");
    let info: Value = serde_json::from_str(
        &std::fs::read_to_string(common::repo().join("models/models_info.json")).unwrap(),
    )
    .unwrap();
    for o in &card.objects {
        let e = o
            .extent_mm
            .unwrap_or_else(|| panic!("{} has no extent_mm", o.name));
        let m = &info[o.id.to_string()];
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            assert_eq!(
                e.min[i],
                m[format!("min_{axis}")].as_f64().unwrap(),
                "{}",
                o.name
            );
            assert_eq!(
                e.size[i],
                m[format!("size_{axis}")].as_f64().unwrap(),
                "{}",
                o.name
            );
        }
    }
}

/// The offset rule end to end: a tiny model with an offset output (values beyond the card's
/// 2-cell clamp) decodes through ort to the keypoints Python's `geometry.decode_by_rule` gives
/// on onnxruntime's outputs for the same input; the offsets move positions further than the
/// log-parabola's half cell could.
#[test]
fn offset_rule_gives_pythons_keypoints() {
    let card_path = fixture_dir().join("tiny_offsets.yaml");
    let mut net = KeypointNetwork::load(&card_path, 2).expect("the offsets fixture loads");
    let c = net.card().clone();
    assert_eq!(c.output.decoding, Decoding::Offsets { radius_cells: 2.0 });
    let (n, m) = (c.input.width, c.output.width);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
    let (iw, ih) = (160usize, 120usize);
    let data: Vec<u8> = (0..iw * ih * 3).map(|_| rng.random()).collect();
    let view = RgbView {
        width: iw,
        height: ih,
        stride: 3 * iw,
        data: &data,
    };
    let b = [20.5, 15.0, 90.0, 70.0];
    let (win, input) = card_input(&view, &c, b);
    let requests: Vec<CropRequest> = (0..c.objects.len())
        .map(|object| CropRequest { object, bbox_px: b })
        .collect();
    let preds = net.predict(&view, &requests).unwrap();
    let heatmaps = net.run_raw(&input, 1).unwrap();
    let req = json!({"shape": [1, 3, n, n], "data": input});
    let out: Value = serde_json::from_str(&common::python_peer(
        "onnx_peer.py",
        &["decode", card_path.to_str().unwrap()],
        req.to_string().as_bytes(),
    ))
    .unwrap();
    let (mut compared, mut beyond_half_cell, mut worst, mut worst_s) = (0, 0, 0.0f64, 0.0f64);
    for (o, pred) in c.objects.iter().zip(&preds) {
        for k in 0..o.channel_count {
            let ch = o.channel_start + k;
            // A near-tie of the argmax may fall either way between two runtimes: skip it.
            if out["gaps"][0][ch].as_f64().unwrap() < 1e-4 {
                continue;
            }
            let p = &out["positions"][0][ch];
            let g = nalgebra::Point2::new(p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
            worst = worst.max((pred.keypoints_px[k] - win.grid_to_image(g, m)).norm());
            worst_s =
                worst_s.max((pred.confidences[k] - out["peaks"][0][ch].as_f64().unwrap()).abs());
            let lp =
                metapose::keypoints::decode_channel(&heatmaps[ch * m * m..(ch + 1) * m * m], m, m);
            if (lp.position - g).amax() > 0.5 + 1e-6 {
                beyond_half_cell += 1;
            }
            compared += 1;
        }
    }
    println!(
        "offset rule: {compared} channels compared, max |Rust − Python| {worst:.2e} px, \
         confidence {worst_s:.2e}; {beyond_half_cell} moved > 0.5 cell from the log-parabola"
    );
    assert!(
        compared >= 60,
        "only {compared} channels without a near-tie"
    );
    assert!(worst <= 1e-3 && worst_s <= 1e-4, "{worst} px, {worst_s}");
    assert!(
        beyond_half_cell >= 10,
        "the offsets were not used ({beyond_half_cell})"
    );
}
