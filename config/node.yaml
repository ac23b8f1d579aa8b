# Parameters of `metapose node` (ROS 2 params-file format). Start with
#   metapose node --ros-args --params-file config/node.yaml [-p name:=value] [-r from:=to]
# Paths are relative to the working directory. These values are the built-in defaults.
# `metapose replay --params-file` and `metapose eval --params-file` read the same file (the
# live-only transport, QoS and publishing parameters are then ignored).
metapose:
  ros__parameters:
    # Keypoint network (model card beside the .onnx) and failure detectors (<object>.yaml).
    model: models/keypoints.yaml
    detectors: config/detectors
    # Rotation-error threshold τ of the detectors applied, degrees (5 or 10 are trained).
    tau_deg: 5.0
    # Per-object decision thresholds on the failure probability, replacing the trained t*:
    #   thresholds:
    #     ape: 0.3
    # PnP: keypoints with confidence above min_confidence take part; RANSAC inlier threshold
    # reprojection_px (px); pnp_weights binary (1 each, the paper), confidence (s) or confidence^P
    # (s^P; s^4 is the shipped network's inverse error variance: train/error_by_confidence.py).
    min_confidence: 0.3
    reprojection_px: 8.0
    pnp_weights: confidence^4
    # Who reaches ~/accepted: accepted_only (a detector accepted the pose) or
    # allow_no_detector (also objects with a pose but no trained detector).
    gate_policy: accepted_only
    # Risk gate: gate_risk > 0 (e.g. 0.02) replaces each object's threshold by the largest
    # whose failure rate among accepted poses stays at or below gate_risk with probability
    # gate_confidence on the detectors' calibration poses (train-detectors --calibration);
    # an object that cannot be certified accepts nothing. 0 = off.
    gate_risk: 0.0
    gate_confidence: 0.95
    # Translation: for objects whose detector file has a translation detector
    # (train-detectors --models-info), the verdict also needs it to accept the pose.
    gate_translation: true
    # Repair of flagged poses: off, or geometric (PnP without the least consistent keypoints,
    # each hypothesis scored by the same detector; render-free detectors only). A hypothesis
    # replaces the flagged pose only if its failure probability is below the threshold and at
    # most repair_max_ratio times the flagged pose's; PoseFailure then carries both poses.
    repair: "off"
    repair_max_ratio: 0.5
    # Detector class ids → model-card objects (name or BOP id), e.g. a YOLO's "0" → drill:
    #   class_map:
    #     "0": drill
    # and the objects to estimate (any other detection is unscored, excluded_class):
    #   classes: [drill, can]
    # An id neither mapped nor in the model card is unscored, unknown_object.
    classes: []
    # Rectified images: intrinsics from the CameraInfo's P, no distortion (K and D ignored).
    input_is_rectified: false
    # Frame id for inputs whose header has none ("" = leave it empty).
    frame_id: ""
    # Each accepted object as a TF frame <tf_prefix><object>_<detection index> under the
    # image's frame, on /tf (replay writes the same /tf into its results bag).
    publish_tf: true
    tf_prefix: metapose_
    # Also publish the accepted objects in this frame (e.g. base_link) on ~/accepted_in_target,
    # looked up through /tf and /tf_static at the image's stamp ("" = off). A frame whose
    # transform is missing gets no message there and is counted (tf_* in /diagnostics); the
    # camera-frame outputs never wait for TF.
    target_frame: ""
    # Track the objects in this fixed frame (e.g. world, map, odom; with a static camera its own
    # frame), through /tf and /tf_static at each image's stamp ("" = off). A static object's
    # pose must agree from frame to frame: each pose gets its track's consensus and, where the
    # object's detector file has a temporal detector for tau_deg, the failure probability of
    # single-frame plus track features (~/pose_failures says which). A frame whose transform
    # is missing is scored without tracking and counted (tf_* in /diagnostics).
    fixed_frame: ""
    # With fixed_frame: ~/accepted holds back a pose unless its track accepted 3 of its last 5
    # frames and the pose is within 10 degrees and 0.1 diameters of the track's consensus.
    stability_gate: false
    # ~/markers (visualization_msgs/MarkerArray): per object a box of its model extent at the
    # pose, green accepted / red rejected / grey unscored, and a label "class p=0.12".
    publish_markers: true
    # raw (subscribe `image`, sensor_msgs/Image) or compressed (`image/compressed`).
    image_transport: raw
    # camera_info durability: volatile, or transient_local for a driver that publishes its
    # camera info once, latched (reliable; that camera info then serves every image, whatever
    # max_camera_info_age_ms says).
    camera_info_durability: volatile
    # Frame matching: image ↔ detections within slop_ms; camera info within max age.
    slop_ms: 5.0
    max_camera_info_age_ms: 1000.0
    sync_queue: 8
    # Keep-last depths: inputs (best effort, sensor data) and outputs (reliable; deep enough
    # for a burst of unscored frames to reach a slow subscriber).
    input_depth: 5
    output_depth: 100
    # Complete frames that may wait while the network is busy: 1, the newest frame wins and
    # latency never builds up; N > 1 keeps the N newest in arrival order (every frame of a
    # burst scored, later). A frame pushed out is reported unscored as stale_frame.
    frame_queue_depth: 1
    # onnxruntime intra-op threads.
    threads: 2
    # Publish ~/overlay/compressed (JPEG: box in verdict colour, keypoints, pose axes).
    overlay: false
    # Meta Pose-Full: also render each object at its pose (meshes: obj_<id:06>.ply), run the
    # network on the render and compare masks. Needs Full detectors, e.g.
    # detectors: config/detectors-full (metapose train-detectors --method metapose-full).
    full: false
    meshes: models
    # With full: subscribe `masks` (an external segmenter's instance label image, mono8/mono16,
    # label i+1 = detection i of the Detection2DArray with the same stamp) instead of the mask head.
    masks: false
    # Least time between two ~/reestimate requests for one object, s of image stamp.
    reestimate_cooldown_s: 1.0
    # Period of /diagnostics, s.
    diagnostics_period_s: 1.0
    # Talk on 127.0.0.1 only (nothing leaves the machine).
    loopback_only: false
