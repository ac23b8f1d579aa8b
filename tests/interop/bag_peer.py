#!/usr/bin/env python3
"""Independent bag peer for tests/bag_interop.rs, built on PyPI's rosbags and mcap-ros2-support.

  bag_peer.py write --dataset D --split test --out DIR [--max-images N]
      Writes the BOP split as a rosbag2 directory (MCAP storage) with rosbags' own serialiser:
      the same topics, types and stamps as `metapose bag from-bop --box-centre-noise 0
      --box-scale-noise 0` (exact bbox_visib boxes), so both bags hold the same frames.
  bag_peer.py read --bag FILE
      Reads a metapose results bag with rosbags (types from the bag's own schema text) and with
      mcap-ros2-support (dynamic decoding), prints JSON: per topic the type and message count,
      and every PoseFailure as both libraries decoded it.
"""
import argparse
import json
import math
import pathlib

import cv2
import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

REPO = pathlib.Path(__file__).resolve().parents[2]
START_NS = 1_765_000_000_000_000_000
PERIOD_NS = 100_000_000
FRAME = "camera_color_optical_frame"


def typestore_with_project_types():
    """Jazzy's store plus vision_msgs (not in rosbags) and metapose_msgs, from their .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted((REPO / "src/ros/interfaces/vision_msgs").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"vision_msgs/msg/{path.stem}"))
    for path in sorted((REPO / "msg").glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"metapose_msgs/msg/{path.stem}"))
    store.register(types)
    return store


def quaternion(R):
    """Rotation matrix -> (x, y, z, w), Shepperd's method (independent of nalgebra's)."""
    R = np.asarray(R, dtype=float).reshape(3, 3)
    tr = np.trace(R)
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s)
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k]) * 2
    q = [0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (R[j, i] + R[i, j]) / s
    q[k] = (R[k, i] + R[i, k]) / s
    w = (R[k, j] - R[j, k]) / s
    return (q[0], q[1], q[2], w)


def write(args):
    ts = typestore_with_project_types()
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Image, CameraInfo, Roi = T["sensor_msgs/msg/Image"], T["sensor_msgs/msg/CameraInfo"], T["sensor_msgs/msg/RegionOfInterest"]
    Det2D, Det2DArray = T["vision_msgs/msg/Detection2D"], T["vision_msgs/msg/Detection2DArray"]
    Hyp, HypPose = T["vision_msgs/msg/ObjectHypothesis"], T["vision_msgs/msg/ObjectHypothesisWithPose"]
    BBox, Pose2D, Point2D = T["vision_msgs/msg/BoundingBox2D"], T["vision_msgs/msg/Pose2D"], T["vision_msgs/msg/Point2D"]
    PoseCov, Pose = T["geometry_msgs/msg/PoseWithCovariance"], T["geometry_msgs/msg/Pose"]
    Point, Quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    GT, GTArray = T["metapose_msgs/msg/ObjectGroundTruth"], T["metapose_msgs/msg/GroundTruthArray"]

    def bbox(x, y, w, h):
        return BBox(center=Pose2D(position=Point2D(x=x + w / 2, y=y + h / 2), theta=0.0), size_x=float(w), size_y=float(h))

    root = pathlib.Path(args.dataset) / args.split
    out = pathlib.Path(args.out)
    n = 0
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_img = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        c_info = w.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        c_det = w.add_connection("/detections", "vision_msgs/msg/Detection2DArray", typestore=ts)
        c_gt = w.add_connection("/ground_truth", "metapose_msgs/msg/GroundTruthArray", typestore=ts)
        for scene in sorted(p for p in root.iterdir() if p.is_dir()):
            cams = json.loads((scene / "scene_camera.json").read_text())
            gts = json.loads((scene / "scene_gt.json").read_text())
            infos = json.loads((scene / "scene_gt_info.json").read_text())
            for im in sorted(cams, key=int):
                if args.max_images is not None and n >= args.max_images:
                    return
                stamp_ns = START_NS + n * PERIOD_NS
                hdr = Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=FRAME)
                bgr = cv2.imread(str(scene / "rgb" / f"{int(im):06d}.png"), cv2.IMREAD_COLOR)
                rgb = np.ascontiguousarray(bgr[:, :, ::-1])
                h, wd = rgb.shape[:2]
                w.write(c_img, stamp_ns, ts.serialize_cdr(Image(
                    header=hdr, height=h, width=wd, encoding="rgb8", is_bigendian=0, step=3 * wd,
                    data=rgb.reshape(-1)), "sensor_msgs/msg/Image"))
                K = [float(v) for v in cams[im]["cam_K"]]
                P = np.array([K[0], K[1], K[2], 0, K[3], K[4], K[5], 0, K[6], K[7], K[8], 0], dtype=float)
                w.write(c_info, stamp_ns, ts.serialize_cdr(CameraInfo(
                    header=hdr, height=h, width=wd, distortion_model="plumb_bob", d=np.zeros(5),
                    k=np.array(K), r=np.eye(3).reshape(-1), p=P, binning_x=0, binning_y=0,
                    roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)),
                    "sensor_msgs/msg/CameraInfo"))
                dets, objs = [], []
                for inst, (g, info) in enumerate(zip(gts[im], infos[im])):
                    x, y, bw, bh = info["bbox_visib"]
                    if bw > 0 and bh > 0:
                        dets.append(Det2D(header=hdr, results=[HypPose(
                            hypothesis=Hyp(class_id=str(g["obj_id"]), score=1.0),
                            pose=PoseCov(pose=Pose(position=Point(x=0.0, y=0.0, z=0.0),
                                                   orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)),
                                         covariance=np.zeros(36)))],
                            bbox=bbox(x, y, bw, bh), id=str(inst)))
                    qx, qy, qz, qw = quaternion(g["cam_R_m2c"])
                    t = [v / 1000.0 for v in g["cam_t_m2c"]]
                    objs.append(GT(object_id=g["obj_id"], instance=inst,
                                   pose=Pose(position=Point(x=t[0], y=t[1], z=t[2]),
                                             orientation=Quat(x=qx, y=qy, z=qz, w=qw)),
                                   visib_fract=float(info["visib_fract"]), bbox_visib=bbox(x, y, bw, bh)))
                w.write(c_det, stamp_ns, ts.serialize_cdr(Det2DArray(header=hdr, detections=dets),
                                                          "vision_msgs/msg/Detection2DArray"))
                w.write(c_gt, stamp_ns, ts.serialize_cdr(GTArray(header=hdr, scene_id=int(scene.name), im_id=int(im),
                                                                 objects=objs), "metapose_msgs/msg/GroundTruthArray"))
                n += 1


def failure_summary(objects, get):
    return [{"id": get(o, "id"), "verdict": int(get(o, "verdict")), "status": get(o, "status"),
             "p": None if math.isnan(get(o, "failure_probability")) else get(o, "failure_probability"),
             "z": get(get(get(o, "pose"), "position"), "z")} for o in objects]


def read(args):
    out = {"rosbags": {}, "mcap_ros2": {}}
    getattr_ = getattr
    store = get_typestore(Stores.EMPTY)
    with Reader(args.bag) as r:
        for c in r.connections:
            store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        topics = {}
        for c, t, raw in r.messages():
            e = topics.setdefault(c.topic, {"type": c.msgtype, "count": 0, "failures": []})
            e["count"] += 1
            msg = store.deserialize_cdr(raw, c.msgtype)
            if c.msgtype == "metapose_msgs/msg/PoseFailureArray":
                e["failures"].append({"stamp": msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                                      "objects": failure_summary(msg.objects, getattr_)})
            if c.msgtype == "sensor_msgs/msg/CompressedImage":
                img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
                e.setdefault("decoded_jpegs", 0)
                e["decoded_jpegs"] += int(img is not None and img.size > 0)
        out["rosbags"] = topics
    from mcap_ros2.reader import read_ros2_messages
    topics = {}
    for m in read_ros2_messages(args.bag):
        ch, schema = m.channel, m.schema
        e = topics.setdefault(ch.topic, {"type": schema.name, "count": 0, "failures": []})
        e["count"] += 1
        if schema.name == "metapose_msgs/msg/PoseFailureArray":
            msg = m.ros_msg
            e["failures"].append({"stamp": msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                                  "objects": failure_summary(msg.objects, getattr_)})
    out["mcap_ros2"] = topics
    print(json.dumps(out))


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write")
    w.add_argument("--dataset", required=True)
    w.add_argument("--split", default="test")
    w.add_argument("--out", required=True)
    w.add_argument("--max-images", type=int)
    r = sub.add_parser("read")
    r.add_argument("--bag", required=True)
    args = ap.parse_args()
    write(args) if args.cmd == "write" else read(args)


if __name__ == "__main__":
    main()
