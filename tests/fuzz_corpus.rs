//! Replays the fuzz corpora (`fuzz/corpus/<target>/`, grown by `cargo +nightly fuzz run`, plus
//! any crash reproducers under `fuzz/regressions/<target>/`) through the same entry points the
//! fuzz targets call, so that every input the fuzzer ever kept is re-checked by CI.
//!
//! `cargo test --release --test fuzz_corpus -- --ignored write_seeds` (re)writes the seed inputs.

use std::path::{Path, PathBuf};

use metapose::bag::{BagCompression, BagOptions, BagWriter};
use metapose::ros::msgs::builtin_interfaces::Time;
use metapose::ros::msgs::sensor_msgs::{CameraInfo, Image};
use metapose::ros::msgs::std_msgs::Header;
use metapose::ros::msgs::vision_msgs::{BoundingBox2D, Detection2D, Detection2DArray};
use metapose::ros::{encode, RosMessage};

fn files(target: &str) -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut out = Vec::new();
    for dir in [
        root.join("corpus").join(target),
        root.join("regressions").join(target),
    ] {
        if let Ok(entries) = std::fs::read_dir(&dir) {
            out.extend(entries.map(|e| e.unwrap().path()).filter(|p| p.is_file()));
        }
    }
    out.sort();
    out
}

#[test]
#[ignore = "run by corpora_replay_under_a_memory_limit"]
fn cdr_corpus_decodes_without_panics() {
    let inputs = files("cdr");
    assert!(
        inputs.len() >= 4,
        "the cdr corpus is committed ({} files)",
        inputs.len()
    );
    for p in inputs {
        metapose::fuzzing::cdr(&std::fs::read(&p).unwrap());
    }
}

#[test]
#[ignore = "run by corpora_replay_under_a_memory_limit"]
fn bag_corpus_reads_without_panics() {
    let inputs = files("bag");
    assert!(
        inputs.len() >= 4,
        "the bag corpus is committed ({} files)",
        inputs.len()
    );
    for p in inputs {
        metapose::fuzzing::bag(&std::fs::read(&p).unwrap());
    }
}

/// Address-space limit of the corpus replays below, KiB: a reader that trusts a declared length
/// (a 43-byte bag that declares a 2.2 GB string) aborts under it instead of reading on.
const MEMORY_LIMIT_KIB: u64 = 1_500_000;

/// Runs this test binary's `test` (ignored, so that it runs only here) in a child shell under
/// `ulimit -v`, and fails if the child fails or is killed.
fn under_memory_limit(test: &str) {
    let me = std::env::current_exe().unwrap();
    let status = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!(
            "ulimit -v {MEMORY_LIMIT_KIB} && exec \"$0\" --ignored --exact {test} --test-threads 1"
        ))
        .arg(&me)
        .status()
        .unwrap();
    assert!(
        status.success(),
        "{test} under ulimit -v {MEMORY_LIMIT_KIB}: {status}"
    );
}

#[test]
fn corpora_replay_under_a_memory_limit() {
    under_memory_limit("bag_corpus_reads_without_panics");
    under_memory_limit("cdr_corpus_decodes_without_panics");
}

fn header() -> Header {
    Header {
        stamp: Time::from_nanos(1_765_000_000_100_000_000),
        frame_id: "cam".into(),
    }
}

fn samples() -> Vec<(u8, Vec<u8>)> {
    let image = Image {
        header: header(),
        height: 2,
        width: 2,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 6,
        data: (0..12).collect(),
    };
    let info = CameraInfo {
        header: header(),
        height: 480,
        width: 640,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [572.4, 0.0, 325.2, 0.0, 573.5, 242.0, 0.0, 0.0, 1.0],
        ..Default::default()
    };
    let dets = Detection2DArray {
        header: header(),
        detections: vec![Detection2D {
            header: header(),
            bbox: BoundingBox2D::from_xywh([10.0, 20.0, 30.0, 40.0]),
            id: "0".into(),
            ..Default::default()
        }],
    };
    vec![(0, encode(&image)), (2, encode(&info)), (3, encode(&dets))]
}

#[test]
#[ignore = "writes fuzz/corpus seeds; run explicitly"]
fn write_seeds() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    let cdr = root.join("cdr");
    let bag = root.join("bag");
    std::fs::create_dir_all(&cdr).unwrap();
    std::fs::create_dir_all(&bag).unwrap();
    for (sel, payload) in samples() {
        let mut data = vec![sel];
        data.extend(&payload);
        std::fs::write(cdr.join(format!("seed-{sel}")), data).unwrap();
    }
    let mut schema = vec![9u8];
    schema.extend(Detection2DArray::schema_text().as_bytes());
    std::fs::write(cdr.join("seed-schema"), schema).unwrap();
    for (i, (compression, chunked, indexed)) in [
        (BagCompression::None, false, false),
        (BagCompression::None, true, true),
        (BagCompression::Zstd, true, true),
        (BagCompression::Lz4, true, false),
    ]
    .into_iter()
    .enumerate()
    {
        let path = bag.join(format!("seed-{i}.mcap"));
        let mut w = BagWriter::create(
            &path,
            BagOptions {
                compression,
                chunked,
                indexed,
                chunk_bytes: 512,
            },
        )
        .unwrap();
        let ch = w.channel::<Detection2DArray>("/detections").unwrap();
        let (_, dets) = &samples()[2];
        w.write_payload(ch, 1, dets).unwrap();
        w.write_payload(ch, 2, dets).unwrap();
        w.finish().unwrap();
    }
}

/// The bags the fuzzer found that broke the mcap crate (a 4 GiB string reservation, a panic on
/// a short attachment record) read as damaged bags: an error at the end, no crash.
#[test]
fn fuzzer_found_bags_are_damaged_not_crashes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/regressions/bag");
    let mut n = 0;
    for entry in std::fs::read_dir(&root).unwrap() {
        let path = entry.unwrap().path();
        let reader = metapose::bag::BagReader::open(&path).unwrap();
        let last = reader.last().expect("at least one item");
        assert!(
            matches!(last, Err(metapose::bag::BagError::Damaged { .. })),
            "{}: {last:?}",
            path.display()
        );
        n += 1;
    }
    assert!(n >= 3);
}

/// The 43-byte bag whose Header declares a 2.2 GB string: `metapose replay` under a 1.5 GB
/// address-space limit reports a damaged bag and exits 1 (no allocation abort, no signal).
#[test]
fn replay_of_a_bag_declaring_a_huge_string_fails_cleanly_under_a_memory_limit() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/regressions/bag");
    let bag = root.join("mcap-header-string-2g-43-bytes");
    assert_eq!(std::fs::metadata(&bag).unwrap().len(), 43);
    let out = tempfile::tempdir().unwrap();
    let run = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!(
            "ulimit -v {MEMORY_LIMIT_KIB} && exec \"$0\" replay \"$1\" --out \"$2\""
        ))
        .arg(env!("CARGO_BIN_EXE_metapose"))
        .arg(&bag)
        .arg(out.path().join("results.mcap"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{err}");
    assert!(err.contains("damaged"), "{err}");
    assert!(err.contains("declares 2264924160 bytes"), "{err}");
}
