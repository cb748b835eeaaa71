"""Writes ROS 1 bags from a changedet sequence folder with Debian's python3-rosbag, an
writer independent of the C++ reader (BagSequence). Used by tests/cpp/test_core_bag.cpp (as a
program), tests/python/test_bag.py (as a module) and to make the fuzz seeds of
tests/fuzz/corpus/bag/ (`bag_writer.py seeds DIR`).

    bag_writer.py write SEQ_DIR OUT.bag [--encoding E] [--topic T] [--camera-info]
                  [--poses odometry|pose_stamped] [--compression none|bz2|lz4] ...

Frame i of the folder becomes the image message with header stamp i seconds (the folder's own
time stamps) recorded at i + 0.01 s; poses.txt rows become pose messages at the same stamps
(camera-to-world: position = t, orientation = the quaternion of R); calib.txt becomes a
CameraInfo message on <camera namespace>/camera_info.
"""
import argparse
import math
import pathlib
import sys

import numpy as np

try:
    import genpy
    import rosbag
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image
    HAVE_ROSBAG = True
except ImportError:  # python3-rosbag (or the message packages) absent: callers skip
    HAVE_ROSBAG = False

import cv2


def stamp(t):
    return genpy.Time.from_sec(t) if t else genpy.Time(0, 0)


def quaternion(R):
    """x, y, z, w of a rotation matrix (the largest-component branch, stable near 180 deg)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return x / n, y / n, z / n, w / n


def mosaic_rggb(bgr):
    """A bayer_rggb8 mosaic of a BGR image: R at (0, 0), G at (0, 1) and (1, 0), B at (1, 1)."""
    h, w = bgr.shape[:2]
    out = np.zeros((h, w), np.uint8)
    out[0::2, 0::2] = bgr[0::2, 0::2, 2]
    out[0::2, 1::2] = bgr[0::2, 1::2, 1]
    out[1::2, 0::2] = bgr[1::2, 0::2, 1]
    out[1::2, 1::2] = bgr[1::2, 1::2, 0]
    return out


def image_message(path, encoding, t, step_pad=0, step_override=None, big_endian=False):
    """A sensor_msgs/Image (raw encodings) or CompressedImage (png, jpeg; file: the file's own
    bytes) of an image file."""
    if encoding == "file":  # a CompressedImage of the image file's own bytes
        m = CompressedImage()
        m.header.stamp = stamp(t)
        m.format = "png" if str(path).endswith(".png") else "jpeg"
        m.data = pathlib.Path(path).read_bytes()
        return m
    if encoding in ("png", "jpeg"):
        m = CompressedImage()
        m.header.stamp = stamp(t)
        m.format = encoding
        if encoding == "png" and str(path).endswith(".png"):
            m.data = pathlib.Path(path).read_bytes()  # the folder's own bytes
        else:
            ok, buf = cv2.imencode(".png" if encoding == "png" else ".jpg", cv2.imread(str(path), cv2.IMREAD_COLOR))
            assert ok
            m.data = buf.tobytes()
        return m
    color = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if encoding in ("mono8", "8UC1"):
        a = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    elif encoding in ("bgr8", "8UC3"):
        a = color
    elif encoding == "rgb8":
        a = color[:, :, ::-1]
    elif encoding == "bgra8":
        a = cv2.cvtColor(color, cv2.COLOR_BGR2BGRA)
    elif encoding == "mono16":
        a = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE).astype(np.uint16) * 257
        a = a.astype(">u2" if big_endian else "<u2")
    elif encoding == "bayer_rggb8":
        a = mosaic_rggb(color)
    else:  # an encoding the reader does not know: bytes of a grey image
        a = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    a = np.ascontiguousarray(a)
    h, w = a.shape[:2]
    row = a.strides[0]
    m = Image()
    m.header.stamp = stamp(t)
    m.height, m.width, m.encoding = h, w, encoding
    m.is_bigendian = 1 if big_endian else 0
    if step_pad:
        padded = np.zeros((h, row + step_pad), np.uint8)
        padded[:, :row] = a.view(np.uint8).reshape(h, row)
        m.step, m.data = row + step_pad, padded.tobytes()
    else:
        m.step, m.data = row, a.tobytes()
    if step_override is not None:
        m.step = step_override
    return m


def read_folder(seq):
    seq = pathlib.Path(seq)
    images = sorted(p for p in (seq / "images").iterdir() if p.suffix in (".png", ".jpg"))
    poses = []
    if (seq / "poses.txt").exists():
        for line in (seq / "poses.txt").read_text().split("\n"):
            if line.strip():
                v = [float(x) for x in line.split()]
                poses.append(np.array(v).reshape(3, 4))
    calib = None
    if (seq / "calib.txt").exists():
        calib = [float(x) for x in (seq / "calib.txt").read_text().split()[:4]]
    return images, poses, calib


def camera_namespace(topic):
    ns = topic[: -len("/compressed")] if topic.endswith("/compressed") else topic
    return ns.rsplit("/", 1)[0]


def write_bag(seq, out, encoding="mono8", topic=None, camera_info=True, poses="odometry", compression="none",
              frames=None, stamps=None, extra_image_topic=None, images_too=True, step_pad=0, step_override=None,
              big_endian=False, pose_topic="/odom", short_definitions=False,
              zero_record_time=False):
    """Writes the folder `seq` into the bag `out`; returns the image topic. `stamps` (per frame)
    replaces the header stamps (record times stay i + 0.01, in frame order)."""
    if not HAVE_ROSBAG:
        raise RuntimeError("python3-rosbag is not installed")
    images, pose_rows, calib = read_folder(seq)
    if frames is not None:
        images = images[:frames]
    if topic is None:
        topic = "/camera/image_raw/compressed" if encoding in ("png", "jpeg", "file") else "/camera/image_raw"
    ns = camera_namespace(topic)

    def put(bag, name, msg, t):
        # short_definitions: connection records without the (long) message definition text,
        # which the reader does not need (the fuzz seeds stay small).
        header = None
        if short_definitions:
            header = {"topic": name, "type": msg._type, "md5sum": msg._md5sum, "message_definition": ""}
        bag.write(name, msg, t, connection_header=header)

    with rosbag.Bag(str(out), "w", compression=compression) as bag:
        if camera_info and calib:
            first = cv2.imread(str(images[0]), cv2.IMREAD_GRAYSCALE)
            ci = CameraInfo()
            ci.header.stamp = stamp(0.0)
            ci.height, ci.width = first.shape
            ci.distortion_model = "plumb_bob"
            ci.D = [0.0] * 5
            fx, fy, cx, cy = calib
            ci.K = [fx, 0, cx, 0, fy, cy, 0, 0, 1]
            ci.R = [1, 0, 0, 0, 1, 0, 0, 0, 1]
            ci.P = [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]
            put(bag, ns + "/camera_info", ci, genpy.Time.from_sec(0.005))
        for i, path in enumerate(images):
            t = float(i) if stamps is None else float(stamps[i])
            record = genpy.Time(0, 0) if (zero_record_time and i == 0) else genpy.Time.from_sec(i + 0.01)
            if images_too:
                put(bag, topic, image_message(path, encoding, t, step_pad, step_override, big_endian), record)
            if extra_image_topic:
                put(bag, extra_image_topic, image_message(path, "mono8", t), record)
            if poses and i < len(pose_rows):
                P = pose_rows[i]
                x, y, z, w = quaternion(P[:, :3])
                if poses == "odometry":
                    m = Odometry()
                    m.child_frame_id = "camera"
                    pose = m.pose.pose
                else:
                    m = PoseStamped()
                    pose = m.pose
                m.header.stamp = stamp(float(i))
                m.header.frame_id = "world"
                pose.position.x, pose.position.y, pose.position.z = P[:, 3]
                pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = x, y, z, w
                put(bag, pose_topic, m, record)
    return topic


def seed_folder(tmp):
    """The sequence folder of the fuzz seeds (also ros2_writer.py's): two random 16x12 images,
    calib.txt, poses.txt."""
    seq = pathlib.Path(tmp) / "seq"
    (seq / "images").mkdir(parents=True)
    rng = np.random.default_rng(1)
    for i in range(2):
        img = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
        cv2.imwrite(str(seq / "images" / f"{i:06d}.png"), img)
    (seq / "calib.txt").write_text("20 20 8 6\n")
    (seq / "poses.txt").write_text("".join(f"1 0 0 {i} 0 1 0 0 0 0 1 {0.5 * i}\n" for i in range(2)))
    return seq


def write_seeds(out_dir):
    """Tiny bags (< 20 KB) of two 16x12 images for the fuzz corpus (fuzz_bag's input format: an
    options byte, then the bag): every image encoding kind, pose message and chunk compression."""
    import tempfile
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        seq = seed_folder(tmp)
        # (encoding, chunk compression, poses, CameraInfo): the message definitions in the
        # connection records take most of the bytes, so each seed has few topics.
        cases = [("mono8", "none", "odometry", False), ("bgr8", "lz4", "pose_stamped", False),
                 ("rgb8", "bz2", None, True), ("mono16", "none", None, False), ("bayer_rggb8", "none", None, False),
                 ("png", "none", "pose_stamped", False), ("jpeg", "lz4", None, True)]
        for k, (enc, comp, poses, info) in enumerate(cases):
            bag = pathlib.Path(tmp) / "seed.bag"
            write_bag(seq, bag, encoding=enc, compression=comp, poses=poses, camera_info=info, short_definitions=True)
            # fuzz_bag's input: one byte of topic options (here: alternately none and "/camera/image_raw"), the bag.
            out = out_dir / f"{enc}_{comp}.seed"
            out.write_bytes(bytes([k % 2]) + bag.read_bytes())
            assert out.stat().st_size < 20000, out


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write", help="write a sequence folder into a bag")
    w.add_argument("seq")
    w.add_argument("out")
    w.add_argument("--encoding", default="mono8")
    w.add_argument("--topic")
    w.add_argument("--no-camera-info", action="store_true")
    w.add_argument("--poses", default="odometry", choices=["odometry", "pose_stamped", "none"])
    w.add_argument("--compression", default="none", choices=["none", "bz2", "lz4"])
    w.add_argument("--frames", type=int)
    w.add_argument("--reverse-stamps", action="store_true", help="header stamps in reverse frame order")
    w.add_argument("--stamp-offset", type=float, default=0.0, help="image stamps i + this (poses stay at i)")
    w.add_argument("--extra-image-topic")
    w.add_argument("--no-images", action="store_true")
    w.add_argument("--step-pad", type=int, default=0)
    w.add_argument("--step", type=int, help="write this step whatever the data")
    w.add_argument("--big-endian", action="store_true")
    w.add_argument("--zero-record-time", action="store_true", help="record the first frame at time 0")
    s = sub.add_parser("seeds", help="write the fuzz seeds")
    s.add_argument("out_dir")
    a = ap.parse_args(argv)
    if not HAVE_ROSBAG:
        print("bag_writer: python3-rosbag is not installed", file=sys.stderr)
        return 3
    if a.cmd == "seeds":
        write_seeds(a.out_dir)
        return 0
    n = len(read_folder(a.seq)[0]) if a.frames is None else a.frames
    stamps = [float(n - 1 - i) for i in range(n)] if a.reverse_stamps else None
    if a.stamp_offset:
        stamps = [i + a.stamp_offset for i in range(n)]
    topic = write_bag(a.seq, a.out, encoding=a.encoding, topic=a.topic, camera_info=not a.no_camera_info,
                      poses=None if a.poses == "none" else a.poses, compression=a.compression, frames=a.frames,
                      stamps=stamps, extra_image_topic=a.extra_image_topic, images_too=not a.no_images,
                      step_pad=a.step_pad, step_override=a.step, big_endian=a.big_endian,
                      zero_record_time=a.zero_record_time)
    print(topic)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
