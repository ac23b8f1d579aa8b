#!/usr/bin/env python3
"""Real ROS 2 peers driving `metapose node`, for tests/node_interop.rs.

  ros_peer.py --frames DIR --out FILE.json --domain D [--timeout S] [--set-threshold OBJ=V --after K]

DIR holds manifest.json (per frame: stamp, image size, file of raw rgb8 bytes, camera info,
detections) as the Rust test wrote it from the demo bag. Two independent DDS stacks talk to the
node:
  - ROS 2 Jazzy rclpy (Fast DDS): publishes sensor_msgs/Image and sensor_msgs/CameraInfo on
    /camera/image_raw and /camera/camera_info; subscribes to /metapose/overlay/compressed
    (sensor_msgs/CompressedImage, a package rclpy has).
  - Cyclone DDS (Python IdlStruct types written here from the upstream .msg files, XCDR1 as
    ROS 2 uses): publishes vision_msgs/Detection2DArray on /detections; subscribes to
    /metapose/pose_failures (metapose_msgs/PoseFailureArray), /metapose/detections_3d, /tf
    (tf2_msgs/TFMessage) and /metapose/markers (visualization_msgs/MarkerArray).
  - rclpy also subscribes to /rosout (rcl_interfaces/Log), the node's log lines.
  - With --set-threshold, rclpy's parameter client sets thresholds.OBJ through the node's
    parameter services once K frames have their results (a refused value first), and reads it
    back.
Everything received is written to FILE.json for the Rust side to compare with `metapose replay`.
"""
import argparse
import json
import math
import pathlib
import time
from dataclasses import dataclass, field

import cyclonedds.idl.types as t
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


def ros_type(pkg, name):
    return f"{pkg}::msg::dds_::{name}_"


@dataclass
class Time(IdlStruct, typename=ros_type("builtin_interfaces", "Time")):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class Header(IdlStruct, typename=ros_type("std_msgs", "Header")):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Point2D(IdlStruct, typename=ros_type("vision_msgs", "Point2D")):
    x: t.float64 = 0.0
    y: t.float64 = 0.0


@dataclass
class Pose2D(IdlStruct, typename=ros_type("vision_msgs", "Pose2D")):
    position: Point2D = field(default_factory=Point2D)
    theta: t.float64 = 0.0


@dataclass
class BoundingBox2D(IdlStruct, typename=ros_type("vision_msgs", "BoundingBox2D")):
    center: Pose2D = field(default_factory=Pose2D)
    size_x: t.float64 = 0.0
    size_y: t.float64 = 0.0


@dataclass
class Point(IdlStruct, typename=ros_type("geometry_msgs", "Point")):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename=ros_type("geometry_msgs", "Quaternion")):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
class Vector3(IdlStruct, typename=ros_type("geometry_msgs", "Vector3")):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Pose(IdlStruct, typename=ros_type("geometry_msgs", "Pose")):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseWithCovariance(IdlStruct, typename=ros_type("geometry_msgs", "PoseWithCovariance")):
    pose: Pose = field(default_factory=Pose)
    covariance: t.array[t.float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class ObjectHypothesis(IdlStruct, typename=ros_type("vision_msgs", "ObjectHypothesis")):
    class_id: str = ""
    score: t.float64 = 0.0


@dataclass
class ObjectHypothesisWithPose(
    IdlStruct, typename=ros_type("vision_msgs", "ObjectHypothesisWithPose")
):
    hypothesis: ObjectHypothesis = field(default_factory=ObjectHypothesis)
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)


@dataclass
class Detection2D(IdlStruct, typename=ros_type("vision_msgs", "Detection2D")):
    header: Header = field(default_factory=Header)
    results: t.sequence[ObjectHypothesisWithPose] = field(default_factory=list)
    bbox: BoundingBox2D = field(default_factory=BoundingBox2D)
    id: str = ""


@dataclass
class Detection2DArray(IdlStruct, typename=ros_type("vision_msgs", "Detection2DArray")):
    header: Header = field(default_factory=Header)
    detections: t.sequence[Detection2D] = field(default_factory=list)


@dataclass
class BoundingBox3D(IdlStruct, typename=ros_type("vision_msgs", "BoundingBox3D")):
    center: Pose = field(default_factory=Pose)
    size: Vector3 = field(default_factory=Vector3)


@dataclass
class Detection3D(IdlStruct, typename=ros_type("vision_msgs", "Detection3D")):
    header: Header = field(default_factory=Header)
    results: t.sequence[ObjectHypothesisWithPose] = field(default_factory=list)
    bbox: BoundingBox3D = field(default_factory=BoundingBox3D)
    id: str = ""


@dataclass
class Detection3DArray(IdlStruct, typename=ros_type("vision_msgs", "Detection3DArray")):
    header: Header = field(default_factory=Header)
    detections: t.sequence[Detection3D] = field(default_factory=list)


@dataclass
class PoseFailure(IdlStruct, typename=ros_type("metapose_msgs", "PoseFailure")):
    id: str = ""
    class_id: str = ""
    object_id: t.uint32 = 0
    bbox: BoundingBox2D = field(default_factory=BoundingBox2D)
    pose_valid: bool = False
    pose: Pose = field(default_factory=Pose)
    failure_probability: t.float64 = 0.0
    threshold: t.float64 = 0.0
    tau_deg: t.float64 = 0.0
    verdict: t.uint8 = 0
    status: str = ""
    reason: str = ""
    keypoints_used: t.uint32 = 0
    inliers: t.uint32 = 0
    translation_failure_probability: t.float64 = 0.0
    translation_threshold: t.float64 = 0.0
    repaired: bool = False
    original_pose: Pose = field(default_factory=Pose)
    original_failure_probability: t.float64 = 0.0
    track_id: t.uint32 = 0
    consensus_valid: bool = False
    consensus_pose: Pose = field(default_factory=Pose)
    consensus_rotation_deg: t.float64 = 0.0
    consensus_translation_m: t.float64 = 0.0
    track_agreement: t.float64 = 0.0
    temporal_detector: bool = False
    single_frame_failure_probability: t.float64 = 0.0
    held_by_stability_gate: bool = False


@dataclass
class PoseFailureArray(IdlStruct, typename=ros_type("metapose_msgs", "PoseFailureArray")):
    header: Header = field(default_factory=Header)
    objects: t.sequence[PoseFailure] = field(default_factory=list)
    latency_ms: t.float64 = 0.0


@dataclass
class Transform(IdlStruct, typename=ros_type("geometry_msgs", "Transform")):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename=ros_type("geometry_msgs", "TransformStamped")):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class TFMessage(IdlStruct, typename=ros_type("tf2_msgs", "TFMessage")):
    transforms: t.sequence[TransformStamped] = field(default_factory=list)


@dataclass
class ColorRGBA(IdlStruct, typename=ros_type("std_msgs", "ColorRGBA")):
    r: t.float32 = 0.0
    g: t.float32 = 0.0
    b: t.float32 = 0.0
    a: t.float32 = 0.0


@dataclass
class Duration(IdlStruct, typename=ros_type("builtin_interfaces", "Duration")):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class CompressedImageIdl(IdlStruct, typename=ros_type("sensor_msgs", "CompressedImage")):
    header: Header = field(default_factory=Header)
    format: str = ""
    data: t.sequence[t.uint8] = field(default_factory=list)


@dataclass
class UVCoordinate(IdlStruct, typename=ros_type("visualization_msgs", "UVCoordinate")):
    u: t.float32 = 0.0
    v: t.float32 = 0.0


@dataclass
class MeshFile(IdlStruct, typename=ros_type("visualization_msgs", "MeshFile")):
    filename: str = ""
    data: t.sequence[t.uint8] = field(default_factory=list)


@dataclass
class Marker(IdlStruct, typename=ros_type("visualization_msgs", "Marker")):
    header: Header = field(default_factory=Header)
    ns: str = ""
    id: t.int32 = 0
    type: t.int32 = 0
    action: t.int32 = 0
    pose: Pose = field(default_factory=Pose)
    scale: Vector3 = field(default_factory=Vector3)
    color: ColorRGBA = field(default_factory=ColorRGBA)
    lifetime: Duration = field(default_factory=Duration)
    frame_locked: bool = False
    points: t.sequence[Point] = field(default_factory=list)
    colors: t.sequence[ColorRGBA] = field(default_factory=list)
    texture_resource: str = ""
    texture: CompressedImageIdl = field(default_factory=CompressedImageIdl)
    uv_coordinates: t.sequence[UVCoordinate] = field(default_factory=list)
    text: str = ""
    mesh_resource: str = ""
    mesh_file: MeshFile = field(default_factory=MeshFile)
    mesh_use_embedded_materials: bool = False


@dataclass
class MarkerArray(IdlStruct, typename=ros_type("visualization_msgs", "MarkerArray")):
    markers: t.sequence[Marker] = field(default_factory=list)


def num(x):
    """JSON has no NaN: send it as a string the Rust side parses back."""
    return "NaN" if isinstance(x, float) and math.isnan(x) else x


def pose_dict(p):
    o = p.orientation
    return [p.position.x, p.position.y, p.position.z, o.x, o.y, o.z, o.w]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--set-threshold", help="OBJECT=VALUE: set thresholds.OBJECT through the node's parameter service")
    ap.add_argument("--after", type=int, default=0, help="... once this many frames have their results")
    a = ap.parse_args()
    frames_dir = pathlib.Path(a.frames)
    manifest = json.loads((frames_dir / "manifest.json").read_text())

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image

    rclpy.init()
    node = rclpy.create_node("interop_peer")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    image_pub = node.create_publisher(Image, "/camera/image_raw", qos)
    info_pub = node.create_publisher(CameraInfo, "/camera/camera_info", qos)
    overlays = []

    def on_overlay(msg):
        overlays.append(
            {
                "stamp": [msg.header.stamp.sec, msg.header.stamp.nanosec],
                "frame_id": msg.header.frame_id,
                "format": msg.format,
                "bytes": len(msg.data),
                "jpeg_magic": bytes(msg.data[:3]).hex(),
            }
        )
        if len(overlays) == 1:
            (frames_dir / "overlay.jpg").write_bytes(bytes(msg.data))

    logs = []
    from rcl_interfaces.msg import Log

    node.create_subscription(
        Log,
        "/rosout",
        lambda m: logs.append({"name": m.name, "level": int(m.level), "msg": m.msg}),
        QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
    )
    node.create_subscription(
        CompressedImage,
        "/metapose/overlay/compressed",
        on_overlay,
        QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT),
    )

    dp = DomainParticipant(a.domain)
    xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(seconds=1)), Policy.History.KeepLast(50), xcdr1)
    det_writer = DataWriter(dp, Topic(dp, "rt/detections", Detection2DArray), qos=reliable)
    fail_reader = DataReader(dp, Topic(dp, "rt/metapose/pose_failures", PoseFailureArray), qos=reliable)
    d3_reader = DataReader(dp, Topic(dp, "rt/metapose/detections_3d", Detection3DArray), qos=reliable)
    tf_reader = DataReader(dp, Topic(dp, "rt/tf", TFMessage), qos=Qos(Policy.Reliability.Reliable(max_blocking_time=duration(seconds=1)), Policy.History.KeepLast(100), xcdr1))
    marker_reader = DataReader(dp, Topic(dp, "rt/metapose/markers", MarkerArray), qos=reliable)

    deadline = time.monotonic() + a.timeout

    def spin_until(cond, what):
        while not cond():
            if time.monotonic() > deadline:
                raise SystemExit(f"timed out waiting for {what}")
            rclpy.spin_once(node, timeout_sec=0.05)

    spin_until(lambda: image_pub.get_subscription_count() > 0, "the node's image subscription")
    spin_until(lambda: info_pub.get_subscription_count() > 0, "the node's camera_info subscription")
    spin_until(lambda: det_writer.get_publication_matched_status().current_count > 0, "detections match")
    spin_until(lambda: fail_reader.get_subscription_matched_status().current_count > 0, "pose_failures match")
    spin_until(lambda: d3_reader.get_subscription_matched_status().current_count > 0, "detections_3d match")
    spin_until(lambda: tf_reader.get_subscription_matched_status().current_count > 0, "tf match")
    spin_until(lambda: marker_reader.get_subscription_matched_status().current_count > 0, "markers match")
    # Matching is seen from this side first; give the far side a moment (Cyclone loses the first
    # sample to a reader it is still matching).
    t_end = time.monotonic() + 1.5
    spin_until(lambda: time.monotonic() > t_end, "settling")

    failures, dets3, tfs, markers, params = [], [], [], [], {}

    def drain():
        for m in fail_reader.take(N=100):
            failures.append(
                {
                    "stamp": [m.header.stamp.sec, m.header.stamp.nanosec],
                    "frame_id": m.header.frame_id,
                    "latency_ms": m.latency_ms,
                    "objects": [
                        {
                            "id": o.id,
                            "class_id": o.class_id,
                            "object_id": o.object_id,
                            "bbox": [o.bbox.center.position.x, o.bbox.center.position.y, o.bbox.size_x, o.bbox.size_y],
                            "pose_valid": o.pose_valid,
                            "pose": pose_dict(o.pose),
                            "failure_probability": num(o.failure_probability),
                            "threshold": num(o.threshold),
                            "tau_deg": o.tau_deg,
                            "verdict": o.verdict,
                            "status": o.status,
                            "reason": o.reason,
                            "keypoints_used": o.keypoints_used,
                            "inliers": o.inliers,
                            "translation_failure_probability": num(o.translation_failure_probability),
                            "translation_threshold": num(o.translation_threshold),
                            "repaired": o.repaired,
                            "original_pose": pose_dict(o.original_pose),
                            "original_failure_probability": num(o.original_failure_probability),
                        }
                        for o in m.objects
                    ],
                }
            )
        for m in tf_reader.take(N=100):
            tfs.append(
                [
                    {
                        "stamp": [x.header.stamp.sec, x.header.stamp.nanosec],
                        "parent": x.header.frame_id,
                        "child": x.child_frame_id,
                        "transform": [
                            x.transform.translation.x, x.transform.translation.y, x.transform.translation.z,
                            x.transform.rotation.x, x.transform.rotation.y, x.transform.rotation.z, x.transform.rotation.w,
                        ],
                    }
                    for x in m.transforms
                ]
            )
        for m in marker_reader.take(N=100):
            markers.append(
                [
                    {
                        "stamp": [x.header.stamp.sec, x.header.stamp.nanosec],
                        "frame_id": x.header.frame_id,
                        "ns": x.ns,
                        "id": x.id,
                        "type": x.type,
                        "action": x.action,
                        "text": x.text,
                        "color": [x.color.r, x.color.g, x.color.b, x.color.a],
                    }
                    for x in m.markers
                ]
            )
        for m in d3_reader.take(N=100):
            dets3.append(
                {
                    "stamp": [m.header.stamp.sec, m.header.stamp.nanosec],
                    "detections": [
                        {
                            "id": d.id,
                            "class_id": d.results[0].hypothesis.class_id,
                            "score": d.results[0].hypothesis.score,
                            "pose": pose_dict(d.results[0].pose.pose),
                        }
                        for d in m.detections
                    ],
                }
            )

    def set_threshold():
        # rclpy's parameter client against the node's rcl_interfaces services.
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import GetParameters, SetParameters

        obj, value = a.set_threshold.split("=")
        name = f"thresholds.{obj}"
        setter = node.create_client(SetParameters, "/metapose/set_parameters")
        getter = node.create_client(GetParameters, "/metapose/get_parameters")
        spin_until(lambda: setter.service_is_ready() and getter.service_is_ready(), "parameter services")

        def call(client, req):
            fut = client.call_async(req)
            spin_until(fut.done, f"{client.srv_name} answer")
            return fut.result()

        def get():
            v = call(getter, GetParameters.Request(names=[name])).values[0]
            return v.double_value if v.type == ParameterType.PARAMETER_DOUBLE else None

        def put(v):
            req = SetParameters.Request(
                parameters=[Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v))]
            )
            r = call(setter, req).results[0]
            return {"successful": r.successful, "reason": r.reason}

        params["before"] = get()
        params["refused"] = put(2.0)
        params["set"] = put(float(value))
        params["after"] = get()

    for k, f in enumerate(manifest["frames"]):
        if a.set_threshold and k == a.after:
            while len(failures) < k and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.05)
                drain()
            set_threshold()
        sec, nsec = f["stamp"]
        ci = f["camera_info"]
        info = CameraInfo()
        info.header.stamp.sec, info.header.stamp.nanosec = sec, nsec
        info.header.frame_id = f["frame_id"]
        info.width, info.height = ci["width"], ci["height"]
        info.distortion_model = ci["distortion_model"]
        info.d = [float(x) for x in ci["d"]]
        info.k = [float(x) for x in ci["k"]]
        info.r = [float(x) for x in ci["r"]]
        info.p = [float(x) for x in ci["p"]]
        img = Image()
        img.header = info.header
        img.width, img.height = f["width"], f["height"]
        img.encoding = "rgb8"
        img.step = 3 * f["width"]
        img.data = (frames_dir / f["image"]).read_bytes()
        hdr = Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=f["frame_id"])
        dets = Detection2DArray(
            header=hdr,
            detections=[
                Detection2D(
                    header=hdr,
                    results=[ObjectHypothesisWithPose(hypothesis=ObjectHypothesis(class_id=d["class_id"], score=d["score"]))],
                    bbox=BoundingBox2D(center=Pose2D(position=Point2D(x=d["cx"], y=d["cy"])), size_x=d["w"], size_y=d["h"]),
                    id=d["id"],
                )
                for d in f["detections"]
            ],
        )
        info_pub.publish(info)
        image_pub.publish(img)
        det_writer.write(dets)
        # 4 Hz; the test's node queues frames (frame_queue_depth), so a slow machine drops none.
        t_next = time.monotonic() + 0.25
        while time.monotonic() < t_next:
            rclpy.spin_once(node, timeout_sec=0.02)
            drain()

    n = len(manifest["frames"])
    while (len(failures) < n or len(dets3) < n or len(overlays) < n or len(markers) < n) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        drain()
    # /tf carries only frames with accepted objects: give the last ones a moment.
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.05)
        drain()
    out = {"pose_failures": failures, "detections_3d": dets3, "overlays": overlays, "tf": tfs, "markers": markers,
           "parameters": params, "rosout": logs}
    pathlib.Path(a.out).write_text(json.dumps(out))
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
