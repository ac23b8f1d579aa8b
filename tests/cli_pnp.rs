//! `metapose pnp` as a user scripts it: JSON lines in, one answer per line out, in order;
//! malformed lines answer `ok: false` with a reason and the stream goes on.

mod common;

use serde_json::Value;

const GOOD: &str = r#"{"id": "a", "K": [572.4114, 0, 325.2611, 0, 573.57043, 242.04899, 0, 0, 1], "object_points": [[40, 0, 0], [0, 40, 0], [0, 0, 40], [-30, -30, 10], [20, -25, -30]], "image_points": [[357.9703, 242.049], [325.2611, 274.8244], [325.2611, 242.049], [301.0747, 217.8136], [342.348, 220.6471]], "extra": "ignored"}"#;

#[test]
fn answers_every_line_in_order_and_survives_bad_ones() {
    let input = [
        GOOD,
        "this is not json",
        r#"{"id": 2, "K": [1, 2, 3], "object_points": [], "image_points": []}"#,
        r#"{"id": 3, "K": [0, 0, 0, 0, 0, 0, 0, 0, 1], "object_points": [[0,0,0],[1,0,0],[0,1,0],[0,0,1]], "image_points": [[0,0],[1,0],[0,1],[1,1]]}"#,
        r#"{"id": 4, "K": [500, 0, 320, 0, 500, 240, 0, 0, 1], "object_points": [[0,0,0],[1,0,0],[0,1,0]], "image_points": [[0,0],[1,0],[0,1]]}"#,
        r#"{"id": 5, "K": [500, 0, 320, 0, 500, 240, 0, 0, 1], "object_points": [[0,0,0],[10,0,0],[20,0,0],[30,0,0]], "image_points": [[0,0],[1,0],[2,0],[3,1]]}"#,
        "",
        r#"{"id": {"frame": 7}, "K": [500, 0, 320, 0, 500, 240, 0, 0, 1], "object_points": [[0,0,0],[1,0,0],[0,1,0],[0,0,1]], "image_points": [[0,0],[1,0],[0,1],["x",1]]}"#,
        GOOD,
    ]
    .join("\n");
    let out = common::metapose(&["pnp"], input.as_bytes());
    let lines: Vec<Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).expect("each answer is JSON"))
        .collect();
    assert_eq!(lines.len(), 8, "one answer per non-blank line:\n{out}");
    assert_eq!(lines[0]["id"], "a");
    assert_eq!(lines[0]["ok"], true);
    assert_eq!(lines[0]["inliers"], serde_json::json!([0, 1, 2, 3, 4]));
    let t: Vec<f64> = lines[0]["t"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    // The pixels above are the model points at t = (0, 0, 700) mm, R = I, to 1e-4 px.
    assert!(
        (t[2] - 700.0).abs() < 0.5 && t[0].abs() < 0.1 && t[1].abs() < 0.1,
        "{t:?}"
    );
    let reason = |i: usize| lines[i]["error"].as_str().unwrap_or_default().to_string();
    assert_eq!(lines[1]["ok"], false);
    assert_eq!(lines[1]["id"], Value::Null);
    assert!(reason(1).contains("malformed JSON"));
    assert_eq!(lines[2]["id"], 2);
    assert!(reason(2).contains("invalid request"), "{}", reason(2));
    assert!(reason(3).contains("singular"), "{}", reason(3));
    assert!(reason(4).contains("too few points"), "{}", reason(4));
    assert!(reason(5).contains("collinear"), "{}", reason(5));
    assert_eq!(lines[6]["id"], serde_json::json!({"frame": 7}));
    assert!(reason(6).contains("invalid request"));
    assert_eq!(
        lines[7], lines[0],
        "the stream goes on, and the same input gives the same answer"
    );
}
