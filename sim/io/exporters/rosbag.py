"""ROS 2 bag export (``simgen dataset export-rosbag DIR --out OUT``; the ``rosbags`` package, no
ROS install; sqlite3 storage, CDR, ROS 2 Humble message definitions).

One bag per sequence, ``OUT/SEQUENCE/`` (``metadata.yaml`` + ``.db3``). Stamps are the frames'
capture times (``timestamp_s``, seconds from the sequence start). Frames: ``map`` (the world),
``base_link`` (the rig), one per sensor (its body frame, x forward), ``CAMERA_optical`` (the
camera in the OpenCV/ROS optical convention, x right, y down, z forward). Topics:

- ``/tf_static`` (tf2_msgs/TFMessage, once): base_link -> every sensor, camera -> camera_optical
- ``/tf``: map -> base_link (ground truth) per frame
- ``/odom`` (nav_msgs/Odometry, ground truth; twist.linear.x = speed where the drive has one) and
  ``/odom_noisy`` (the noisy ground truth, where the dataset has one)
- ``/LIDAR/points`` (sensor_msgs/PointCloud2, frame LIDAR): fields x, y, z, intensity, time
  (float32; time = s from the sweep start), ring (uint16: panorama row, 0 = the highest beam),
  label (uint16 layer id), instance (uint32); returns only, unordered (height 1)
- ``/CAMERA/image_raw`` (rgb8), ``/CAMERA/depth`` (mono16, millimetres along the optical axis,
  0 = none), ``/CAMERA/labels`` (mono16 layer ids), ``/CAMERA/camera_info`` (K, plumb_bob with
  zero distortion, R = I, P = [K | 0]); all in frame CAMERA_optical.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import ConfigError
from . import sensors_of

NAME = "rosbag"
FORMAT = "simgen-export-rosbag"
REQUIRES = ("rosbags",)
POINT_FIELDS = (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("time", 16, 7), ("ring", 20, 4),
                ("label", 22, 4), ("instance", 24, 6))  # PointField datatypes: 4 UINT16, 6 UINT32, 7 FLOAT32
POINT_DTYPE = np.dtype({"names": ["x", "y", "z", "intensity", "time", "ring", "label", "instance"],
                        "formats": ["<f4", "<f4", "<f4", "<f4", "<f4", "<u2", "<u2", "<u4"],
                        "offsets": [0, 4, 8, 12, 16, 20, 22, 24], "itemsize": 28})


def check(ds, **_opts) -> None:
    if not ds.sensor_names:
        raise ConfigError(str(ds.root), "rig", "the dataset has no sensors to write")


class _Msgs:
    def __init__(self):
        from rosbags.typesys import Stores, get_typestore

        self.ts = get_typestore(Stores.ROS2_HUMBLE)
        self.T = self.ts.types

    def __getattr__(self, name):
        for pkg in ("std_msgs", "builtin_interfaces", "geometry_msgs", "sensor_msgs", "nav_msgs", "tf2_msgs"):
            key = f"{pkg}/msg/{name}"
            if key in self.T:
                return self.T[key]
        raise AttributeError(name)

    def header(self, t: float, frame: str):
        ns = int(round(t * 1e9))
        return self.Header(stamp=self.Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame)

    def pose(self, T: np.ndarray):
        from scipy.spatial.transform import Rotation

        from ...labelers._geometry import rigid_rotation

        q = Rotation.from_matrix(rigid_rotation(T[:3, :3])).as_quat()
        return (self.Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                self.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))

    def tf(self, t: float, parent: str, child: str, T: np.ndarray):
        v, q = self.pose(T)
        return self.TransformStamped(header=self.header(t, parent), child_frame_id=child,
                                     transform=self.Transform(translation=v, rotation=q))

    def odom(self, t: float, T: np.ndarray, speed: float):
        v, q = self.pose(T)
        p = self.Pose(position=self.Point(x=v.x, y=v.y, z=v.z), orientation=q)
        z3 = self.Vector3(x=0.0, y=0.0, z=0.0)
        tw = self.Twist(linear=self.Vector3(x=float(speed), y=0.0, z=0.0), angular=z3)
        return self.Odometry(header=self.header(t, "map"), child_frame_id="base_link",
                             pose=self.PoseWithCovariance(pose=p, covariance=np.zeros(36)),
                             twist=self.TwistWithCovariance(twist=tw, covariance=np.zeros(36)))

    def image(self, t: float, frame: str, arr: np.ndarray, encoding: str):
        a = np.ascontiguousarray(arr)
        h, w = a.shape[:2]
        step = a.strides[0]
        return self.Image(header=self.header(t, frame), height=h, width=w, encoding=encoding, is_bigendian=0,
                          step=step, data=np.frombuffer(a.astype(a.dtype.newbyteorder("<")).tobytes(), np.uint8))

    def cloud(self, t: float, frame: str, p: dict):
        a = np.zeros(len(p["xyz"]), POINT_DTYPE)
        a["x"], a["y"], a["z"] = p["xyz"][:, 0], p["xyz"][:, 1], p["xyz"][:, 2]
        for k in ("intensity", "time", "ring", "label", "instance"):
            a[k] = p[k]
        fields = [self.PointField(name=n, offset=o, datatype=d, count=1) for n, o, d in POINT_FIELDS]
        return self.PointCloud2(header=self.header(t, frame), height=1, width=len(a), fields=fields,
                                is_bigendian=False, point_step=POINT_DTYPE.itemsize,
                                row_step=POINT_DTYPE.itemsize * len(a), data=np.frombuffer(a.tobytes(), np.uint8),
                                is_dense=True)

    def camera_info(self, t: float, frame: str, spec):
        K = np.asarray(spec.K, float)
        P = np.hstack([K, np.zeros((3, 1))])
        roi = self.RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.CameraInfo(header=self.header(t, frame), height=spec.height, width=spec.width,
                               distortion_model="plumb_bob", d=np.zeros(5), k=K.reshape(-1), r=np.eye(3).reshape(-1),
                               p=P.reshape(-1), binning_x=0, binning_y=0, roi=roi)


def write(ds, tmp: Path, **_opts) -> str:
    from rosbags.rosbag2 import Writer

    from ...labelers._geometry import BODY_FROM_OPTICAL
    from ..atomic import read_png
    from ._points import scan_points

    M = _Msgs()
    lids, cams = sensors_of(ds, "lidar"), sensors_of(ds, "camera")
    n_msgs = 0
    for si, seq in enumerate(ds.sequences):
        sub = ds.sequence(seq)
        with Writer(tmp / (seq or f"seq{si:02d}")) as w:
            conns = {}

            def put(topic, msgtype, t, msg):
                nonlocal n_msgs
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, msgtype, typestore=M.ts)
                w.write(conns[topic], int(round(t * 1e9)), bytes(M.ts.serialize_cdr(msg, msgtype)))
                n_msgs += 1

            t0 = sub[0].timestamp
            static = [M.tf(t0, "base_link", s, ds.extrinsic(s)) for s in ds.sensor_names]
            static += [M.tf(t0, c, f"{c}_optical", BODY_FROM_OPTICAL) for c in cams]
            put("/tf_static", "tf2_msgs/msg/TFMessage", t0, M.TFMessage(transforms=static))
            for f in sub:
                t = f.timestamp
                put("/tf", "tf2_msgs/msg/TFMessage", t, M.TFMessage(transforms=[M.tf(t, "map", "base_link", f.pose)]))
                speed = float(f.state.get("speed_mps", 0.0))
                put("/odom", "nav_msgs/msg/Odometry", t, M.odom(t, f.pose, speed))
                if f.pose_noisy is not None:
                    put("/odom_noisy", "nav_msgs/msg/Odometry", t, M.odom(t, f.pose_noisy, speed))
                for lid in lids:
                    put(f"/{lid}/points", "sensor_msgs/msg/PointCloud2", t, M.cloud(t, lid, scan_points(ds, f, lid)))
                for c in cams:
                    sd, opt = f[c], f"{c}_optical"
                    put(f"/{c}/camera_info", "sensor_msgs/msg/CameraInfo", t, M.camera_info(t, opt, ds.spec(c)))
                    if "rgb.png" in sd:
                        put(f"/{c}/image_raw", "sensor_msgs/msg/Image", t, M.image(t, opt, read_png(sd.path("rgb.png")), "rgb8"))
                    if "depth" in sd:  # depth.npy, or a compact frame's depth.zst
                        mm = np.clip(np.round(sd.load("depth").astype(np.float64) * 1000), 0, 65535).astype(np.uint16)
                        put(f"/{c}/depth", "sensor_msgs/msg/Image", t, M.image(t, opt, mm, "mono16"))
                    if "semantic.png" in sd:
                        lab = read_png(sd.path("semantic.png")).astype(np.uint16)
                        put(f"/{c}/labels", "sensor_msgs/msg/Image", t, M.image(t, opt, lab, "mono16"))
    return f"{len(ds.sequences)} bags, {n_msgs} messages"
