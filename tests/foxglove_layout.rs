//! The shipped Foxglove layout (config/foxglove-layout.json) opens panels that exist and
//! shows only topics the node publishes under its default name.

mod common;

use metapose::node::NodeSetup;
use serde_json::Value;

fn panels(layout: &Value, out: &mut Vec<String>) {
    match layout {
        Value::String(id) => out.push(id.clone()),
        Value::Object(split) => {
            panels(&split["first"], out);
            panels(&split["second"], out);
        }
        other => panic!("not a mosaic node: {other}"),
    }
}

#[test]
fn the_foxglove_layout_shows_the_node_s_own_topics() {
    let text = std::fs::read_to_string(common::repo().join("config/foxglove-layout.json")).unwrap();
    let layout: Value = serde_json::from_str(&text).unwrap();
    let setup = NodeSetup::from_args::<&str>(&[]).unwrap();
    let published: Vec<String> = [
        "~/overlay/compressed",
        "~/markers",
        "~/pose_failures",
        "/tf",
        "/diagnostics",
    ]
    .iter()
    .map(|t| setup.topic(t))
    .collect();

    let mut ids = Vec::new();
    panels(&layout["layout"], &mut ids);
    let configs = layout["configById"].as_object().unwrap();
    assert_eq!(ids.len(), configs.len(), "every panel is placed once");
    let mut topics = Vec::new();
    for id in &ids {
        let c = configs
            .get(id)
            .unwrap_or_else(|| panic!("panel {id} has no config"));
        if let Some(t) = c["imageMode"]["imageTopic"].as_str() {
            topics.push(t.to_string());
        }
        if let Some(t) = c["topics"].as_object() {
            topics.extend(t.keys().cloned());
        }
        if let Some(t) = c["topicToRender"].as_str() {
            topics.push(t.to_string());
        }
        if let Some(path) = c["topicPath"].as_str() {
            topics.push(path.split('.').next().unwrap().to_string());
        }
    }
    assert!(topics.len() >= 5, "{topics:?}");
    for t in &topics {
        assert!(
            published.contains(t),
            "{t} is not a node output ({published:?})"
        );
    }
}
