//! A missing onnxruntime library is a clear error that says how to install it (its own test
//! binary: the runtime is loaded once per process).

mod common;

use metapose::keypoints::{KeypointNetwork, NetworkError};

#[test]
fn missing_onnxruntime_says_how_to_install_it() {
    // Set before anything in this test binary loads onnxruntime.
    std::env::set_var("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so.1");
    let err = KeypointNetwork::load(
        &common::repo().join("tests/fixtures/keypoints/tiny.yaml"),
        1,
    )
    .unwrap_err();
    assert!(matches!(err, NetworkError::Runtime { .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("/nonexistent/libonnxruntime.so.1") && msg.contains("setup.sh"),
        "{msg}"
    );
}
