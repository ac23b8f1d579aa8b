//! The BOP reader on a hand-written fixture in LM-O layout (`tests/fixtures/bop_lmo_mini/`, PNGs
//! made by its `generate.py`), and on broken copies of it: every error names the file and field.

use std::path::{Path, PathBuf};

use metapose::bop::{self, BopDataset, BopError, ReadOptions};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bop_lmo_mini")
}

fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        let to = dst.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &to);
        } else {
            std::fs::copy(e.path(), to).unwrap();
        }
    }
}

/// A writable copy of the fixture.
fn fixture_copy() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("lmo");
    copy_dir(&fixture(), &root);
    (tmp, root)
}

fn all_frames(root: &Path, options: ReadOptions) -> Vec<Result<bop::BopFrame, BopError>> {
    BopDataset::open(root, "test")
        .unwrap()
        .frames(options)
        .collect()
}

#[test]
fn reads_the_lmo_layout_fixture() {
    let ds = BopDataset::open(fixture(), "test").unwrap();
    assert_eq!(ds.scene_ids(), &[2, 3]);
    assert_eq!(ds.camera().unwrap().width, 32);
    let mut frames = ds.frames(ReadOptions {
        depth: true,
        masks: true,
        scenes: None,
    });
    let f = frames.next().unwrap().unwrap();
    assert_eq!((f.scene_id, f.im_id), (2, 3));
    assert_eq!(f.image.dimensions(), (32, 24));
    assert_eq!(f.image.get_pixel(5, 3).0, [40, 30, 128]);
    assert_eq!(f.intrinsics.fx, 28.62057);
    assert_eq!(f.intrinsics.cy, 12.1024495);
    assert_eq!(f.depth_scale, Some(0.5));
    assert!(f.world_to_camera.is_none());
    // depth PNG value 2·(1000 + u) × depth_scale 0.5 = 1000 + u mm.
    let d = f.depth.as_ref().unwrap();
    assert_eq!(d.get(7, 20), Some(1007.0));
    assert_eq!(f.instances.len(), 2);
    let i0 = &f.instances[0];
    assert_eq!((i0.inst, i0.obj_id), (0, 1));
    assert_eq!(i0.pose.translation_mm.z, 1014.8770132);
    // Row-major: the second value is R[0][1].
    assert_eq!(i0.pose.rotation[(0, 1)], 0.99404401);
    let info = i0.info.as_ref().unwrap();
    // bop_toolkit's calc_2d_bbox: [x_min, y_min, x_max − x_min, y_max − y_min].
    assert_eq!(info.bbox_visib, [4, 4, 7, 5]);
    assert_eq!(info.visib_fract, 0.75);
    let count = |m: &image::GrayImage| m.pixels().filter(|p| p.0[0] > 0).count() as u64;
    assert_eq!(count(i0.mask.as_ref().unwrap()), info.px_count_all);
    assert_eq!(count(i0.mask_visib.as_ref().unwrap()), info.px_count_visib);
    assert_eq!(f.instances[1].obj_id, 10);

    let g = frames.next().unwrap().unwrap();
    assert_eq!((g.scene_id, g.im_id), (3, 7));
    assert_eq!(g.image.get_pixel(0, 0).0, [0, 0, 64]);
    assert_eq!(
        g.world_to_camera.unwrap().translation_mm,
        nalgebra::Vector3::new(0.0, 0.0, 700.0)
    );
    assert!(g.depth.is_none());
    assert!(g.instances[0].info.is_none() && g.instances[0].mask.is_none());
    assert!(frames.next().is_none());

    // Scene 3 lacks scene_gt_info.json, depth/, mask/ and mask_visib/: all reported, none fatal.
    let missing: Vec<String> = frames
        .missing_optional()
        .iter()
        .map(|m| {
            format!(
                "{}:{}",
                m.path
                    .parent()
                    .unwrap()
                    .file_name()
                    .unwrap()
                    .to_string_lossy(),
                m.what
            )
        })
        .collect();
    assert_eq!(
        missing,
        [
            "000003:scene_gt_info.json",
            "000003:depth folder",
            "000003:mask folder",
            "000003:mask_visib folder"
        ]
    );
}

#[test]
fn dataset_level_files() {
    let ds = BopDataset::open(fixture(), "test").unwrap();
    let info = ds.models_info().unwrap();
    assert_eq!(info.keys().copied().collect::<Vec<_>>(), [1, 5, 10]);
    assert_eq!(info[&1].diameter, 102.099);
    assert_eq!(info[&10].discrete_symmetries().len(), 1);
    assert!(info[&5].symmetries_discrete.is_empty());
    let targets = ds.test_targets().unwrap().unwrap();
    assert_eq!(targets.len(), 3);
    assert_eq!(
        (targets[2].scene_id, targets[2].im_id, targets[2].obj_id),
        (3, 7, 5)
    );
}

#[test]
fn only_selected_scenes_are_streamed() {
    let ds = BopDataset::open(fixture(), "test").unwrap();
    let ids: Vec<_> = ds
        .frames(ReadOptions {
            scenes: Some(vec![3]),
            ..Default::default()
        })
        .map(|f| f.unwrap().im_id)
        .collect();
    assert_eq!(ids, [7]);
}

/// Rewrites a JSON file of the copy through a closure on its text.
fn edit(root: &Path, rel: &str, f: impl Fn(String) -> String) -> PathBuf {
    let p = root.join(rel);
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, f(text)).unwrap();
    p
}

fn first_error(root: &Path) -> BopError {
    all_frames(
        root,
        ReadOptions {
            depth: true,
            masks: true,
            scenes: None,
        },
    )
    .into_iter()
    .find_map(Result::err)
    .expect("an error")
}

#[test]
fn missing_field_names_file_entry_and_field() {
    let (_tmp, root) = fixture_copy();
    let p = edit(&root, "test/000002/scene_gt.json", |t| {
        t.replacen("\"obj_id\": 10", "\"obj\": 10", 1)
    });
    let err = first_error(&root);
    match &err {
        BopError::MissingField { path, entry, field } => {
            assert_eq!(path, &p);
            assert_eq!(entry, "image 3, instance 1");
            assert_eq!(field, "obj_id");
        }
        other => panic!("wrong error {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("scene_gt.json") && msg.contains("`obj_id`"),
        "{msg}"
    );
}

#[test]
fn wrong_type_names_field_and_what_was_found() {
    let (_tmp, root) = fixture_copy();
    edit(&root, "test/000002/scene_camera.json", |t| {
        t.replace("\"depth_scale\": 0.5", "\"depth_scale\": \"0.5\"")
    });
    let err = first_error(&root);
    let msg = err.to_string();
    assert!(
        matches!(&err, BopError::WrongType { field, .. } if field == "depth_scale"),
        "{msg}"
    );
    assert!(
        msg.contains("scene_camera.json") && msg.contains("a string"),
        "{msg}"
    );

    // A rotation with 8 values is a wrong type too, named by its field.
    let (_tmp2, root2) = fixture_copy();
    edit(&root2, "test/000003/scene_gt.json", |t| {
        t.replace(
            "[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]",
            "[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0]",
        )
    });
    let err = first_error(&root2);
    assert!(
        matches!(&err, BopError::WrongType { field, entry, .. } if field == "cam_R_m2c" && entry == "image 7, instance 0"),
        "{err}"
    );
    // The broken scene does not stop the stream: scene 2 still reads.
    let ok = all_frames(&root2, ReadOptions::default())
        .into_iter()
        .filter(Result::is_ok)
        .count();
    assert_eq!(ok, 1);
}

#[test]
fn bad_values_and_bad_json() {
    let (_tmp, root) = fixture_copy();
    edit(&root, "test/000002/scene_gt_info.json", |t| {
        t.replace("\"visib_fract\": 0.75", "\"visib_fract\": 1.75")
    });
    assert!(
        matches!(first_error(&root), BopError::InvalidValue { field, .. } if field == "visib_fract")
    );

    let (_tmp, root) = fixture_copy();
    edit(&root, "test/000002/scene_camera.json", |t| {
        t.replace("[28.62057, 0.0", "[0.0, 0.0")
    });
    assert!(matches!(first_error(&root), BopError::InvalidValue { field, .. } if field == "cam_K"));

    let (_tmp, root) = fixture_copy();
    let p = edit(&root, "test/000002/scene_gt.json", |t| t.replace("}]", "]"));
    match first_error(&root) {
        BopError::Json { path, line, .. } => assert_eq!((path, line), (p, 2)),
        other => panic!("{other:?}"),
    }

    let (_tmp, root) = fixture_copy();
    edit(&root, "test/000002/scene_gt.json", |t| {
        t.replace("\"3\"", "\"three\"")
    });
    assert!(matches!(first_error(&root), BopError::BadKey { key, .. } if key == "three"));

    let (_tmp, root) = fixture_copy();
    edit(&root, "test/000002/scene_gt_info.json", |t| {
        let i = t.find(", {\"bbox_obj\": [16").unwrap();
        let j = t.rfind(']').unwrap();
        format!("{}{}", &t[..i], &t[j..])
    });
    assert!(matches!(first_error(&root), BopError::Inconsistent { .. }));

    let (_tmp, root) = fixture_copy();
    edit(&root, "models/models_info.json", |t| {
        t.replace("\"diameter\": 196.463", "\"diameter\": null")
    });
    let err = BopDataset::open(&root, "test")
        .unwrap()
        .models_info()
        .unwrap_err();
    assert!(
        matches!(&err, BopError::WrongType { entry, field, .. } if entry == "object 5" && field == "diameter"),
        "{err}"
    );
}

#[test]
fn wrong_image_size_and_corrupt_png() {
    // An rgb image of 31×24 against camera.json's 32×24.
    let (_tmp, root) = fixture_copy();
    let p = root.join("test/000003/rgb/000007.png");
    image::RgbImage::new(31, 24).save(&p).unwrap();
    let errs: Vec<_> = all_frames(&root, ReadOptions::default())
        .into_iter()
        .filter_map(Result::err)
        .collect();
    assert_eq!(errs.len(), 1);
    match &errs[0] {
        BopError::ImageSize {
            path,
            actual_width,
            expected_width,
            ..
        } => assert_eq!((path, *actual_width, *expected_width), (&p, 31, 32)),
        other => panic!("{other:?}"),
    }

    // A mask of the wrong size, with no camera.json: checked against the rgb image.
    let (_tmp, root) = fixture_copy();
    std::fs::remove_file(root.join("camera.json")).unwrap();
    let p = root.join("test/000002/mask_visib/000003_000001.png");
    image::GrayImage::new(32, 20).save(&p).unwrap();
    match first_error(&root) {
        BopError::ImageSize {
            path,
            actual_height,
            expected_height,
            ..
        } => {
            assert_eq!((path, actual_height, expected_height), (p, 20, 24))
        }
        other => panic!("{other:?}"),
    }

    // A truncated depth PNG.
    let (_tmp, root) = fixture_copy();
    let p = root.join("test/000002/depth/000003.png");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    match first_error(&root) {
        BopError::ImageDecode { path, .. } => assert_eq!(path, p),
        other => panic!("{other:?}"),
    }

    // A colour image where depth belongs.
    let (_tmp, root) = fixture_copy();
    let p = root.join("test/000002/depth/000003.png");
    image::RgbImage::new(32, 24).save(&p).unwrap();
    assert!(matches!(first_error(&root), BopError::ImageFormat { path, .. } if path == p));

    // A missing rgb image is an error for that frame only.
    let (_tmp, root) = fixture_copy();
    std::fs::remove_file(root.join("test/000002/rgb/000003.png")).unwrap();
    let res = all_frames(&root, ReadOptions::default());
    assert!(matches!(&res[0], Err(BopError::MissingFile { .. })));
    assert!(res[1].is_ok());
}

#[test]
fn missing_scene_camera_and_split() {
    let (_tmp, root) = fixture_copy();
    std::fs::remove_file(root.join("test/000003/scene_camera.json")).unwrap();
    assert!(
        matches!(first_error(&root), BopError::MissingFile { path, .. } if path.ends_with("000003/scene_camera.json"))
    );
    assert!(matches!(
        BopDataset::open(&root, "val"),
        Err(BopError::Io { .. })
    ));
}

#[test]
fn writers_round_trip_through_the_reader() {
    use metapose::bop::json::{write_bop_list, write_bop_map};
    use metapose::geometry::Pose;
    use std::collections::BTreeMap;
    let (_tmp, root) = fixture_copy();
    let scene = root.join("test/000002");
    let ds = BopDataset::open(&root, "test").unwrap();
    let ann = ds.scene(2).unwrap();
    write_bop_map(&scene.join("scene_gt.json"), ann.gt.as_ref().unwrap()).unwrap();
    write_bop_map(
        &scene.join("scene_gt_info.json"),
        ann.gt_info.as_ref().unwrap(),
    )
    .unwrap();
    write_bop_map(&scene.join("scene_camera.json"), &ann.camera).unwrap();
    // Our writer gives back exactly the hand-written (bop_toolkit-formatted) files.
    for name in ["scene_gt.json", "scene_gt_info.json", "scene_camera.json"] {
        assert_eq!(
            std::fs::read_to_string(scene.join(name)).unwrap(),
            std::fs::read_to_string(fixture().join("test/000002").join(name))
                .unwrap()
                .trim_end(),
            "{name}"
        );
    }
    let targets = ds.test_targets().unwrap().unwrap();
    let p = root.join("t.json");
    write_bop_list(&p, &targets).unwrap();
    assert_eq!(
        std::fs::read_to_string(&p).unwrap(),
        std::fs::read_to_string(fixture().join("test_targets_bop19.json"))
            .unwrap()
            .trim_end()
    );
    let mut m = BTreeMap::new();
    m.insert(
        0,
        vec![bop::GtPose::new(
            4,
            &Pose::from_row_major(
                &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                &[1e-5, 2.5, 1e3],
            ),
        )],
    );
    assert_eq!(
        metapose::bop::json::bop_map_string(&m),
        "{\n  \"0\": [{\"cam_R_m2c\": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], \"cam_t_m2c\": [1e-05, 2.5, 1000.0], \"obj_id\": 4}]\n}"
    );
    // Depth written as uint16 reads back at depth_scale.
    let vals = bop::depth_mm_to_u16(&[0.0, 500.04, 6553.5, 7000.0], 0.1);
    assert_eq!(vals, [0, 5000, 65535, 0]);
    let dp = root.join("d.png");
    bop::write_u16_png(&dp, 4, 1, &vals).unwrap();
    let d = bop::read_depth_mm(&dp, 0.1, Some((4, 1))).unwrap();
    assert!((d.depth_mm[1] - 500.0).abs() < 1e-3 && (d.depth_mm[2] - 6553.5).abs() < 1e-2);
}
