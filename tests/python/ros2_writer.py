"""Writes ROS 2 bags from a changedet sequence folder at test time, independently of the C++ reader
(Ros2BagSequence): MCAP files by a minimal writer after the published format (https://mcap.dev/spec:
records, chunks uncompressed or lz4 through python3-lz4, message indexes, summary with chunk
indexes, footer) and rosbag2 SQLite files (.db3) through Python's sqlite3 with rosbag2's schema.
The CDR bytes are written here after the ROS 2 message definitions (little endian, XCDR1 alignment).
The committed fixtures of tests/fixtures/ros2/ come from another writer (@mcap/core, see
scripts/fixtures/make_mcap.mjs). Used by tests/python/test_ros2_bag.py (as a module),
tests/cpp/test_core_ros2_bag.cpp (as a program) and for the fuzz seeds of tests/fuzz/corpus/mcap,
db3 (`ros2_writer.py seeds mcap|db3 DIR`).

    ros2_writer.py write SEQ_DIR OUT (.mcap | .db3 | a folder: rosbag2 layout)
                   [--encoding file|png|mono8|bgr8|...] [--compression none|lz4] [--no-summary]

As bag_writer.py for ROS 1: frame i has header stamp i s and is logged at i + 0.01 s; poses.txt
rows become nav_msgs/msg/Odometry on /odom at the same stamps; calib.txt a CameraInfo message.
"""
import argparse
import pathlib
import sqlite3
import struct
import sys

import cv2
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bag_writer import camera_namespace, quaternion, read_folder, seed_folder  # noqa: E402

try:
    import lz4.frame
    HAVE_LZ4 = True
except ImportError:
    HAVE_LZ4 = False


class Cdr:
    """CDR little endian: the encapsulation header, then fields aligned to their size."""

    def __init__(self):
        self.b = bytearray(b"\x00\x01\x00\x00")

    def _align(self, n):
        while (len(self.b) - 4) % n:
            self.b.append(0)

    def put(self, fmt, *v):
        self._align(struct.calcsize(fmt))
        self.b += struct.pack("<" + fmt, *v)
        return self

    def string(self, s):
        raw = s.encode() + b"\x00"
        self.put("I", len(raw))
        self.b += raw
        return self

    def u8seq(self, data):
        self.put("I", len(data))
        self.b += data
        return self

    def header(self, t, frame="camera"):
        sec = int(np.floor(t))
        return self.put("i", sec).put("I", int(round((t - sec) * 1e9))).string(frame)


def image_message(path, encoding, t, step=None):
    """sensor_msgs/msg/Image or CompressedImage (file: the image file's own bytes)."""
    c = Cdr().header(t)
    if encoding in ("file", "png", "jpeg"):
        if encoding == "file":
            data = pathlib.Path(path).read_bytes()
            fmt = "png" if str(path).endswith(".png") else "jpeg"
        else:
            ok, buf = cv2.imencode("." + ("png" if encoding == "png" else "jpg"), cv2.imread(str(path)))
            data, fmt = buf.tobytes(), encoding
        return c.string(fmt).u8seq(data).b, "sensor_msgs/msg/CompressedImage"
    a = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if encoding == "mono8" else cv2.IMREAD_COLOR)
    if encoding == "rgb8":
        a = a[:, :, ::-1]
    a = np.ascontiguousarray(a)
    h, w = a.shape[:2]
    c.put("I", h).put("I", w).string(encoding).put("B", 0).put("I", step if step is not None else a.strides[0])
    return c.u8seq(a.tobytes()).b, "sensor_msgs/msg/Image"


def camera_info_message(width, height, calib):
    fx, fy, cx, cy = calib
    c = Cdr().header(0.0).put("I", height).put("I", width).string("plumb_bob").put("I", 5)
    for v in [0.0] * 5 + [fx, 0, cx, 0, fy, cy, 0, 0, 1] + [1, 0, 0, 0, 1, 0, 0, 0, 1] + \
            [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]:
        c.put("d", v)
    return c.put("I", 0).put("I", 0).put("I", 0).put("I", 0).put("I", 0).put("I", 0).put("B", 0).b


def odometry_message(t, P):
    c = Cdr().header(t, "world").string("camera")
    x, y, z, w = quaternion(P[:, :3])
    for v in list(P[:, 3]) + [x, y, z, w] + [0.0] * (36 + 6 + 36):
        c.put("d", float(v))
    return c.b


def bag_messages(seq, encoding="file", frames=None, topic=None, step=None, extra_image_topic=None):
    """(topic, type, [(log time ns, bytes)]) lists of a sequence folder, in write order."""
    images, poses, calib = read_folder(seq)
    images = images[:frames] if frames is not None else images
    first_type = image_message(images[0], encoding, 0.0)[1]
    if topic is None:
        topic = "/camera/image_raw/compressed" if first_type.endswith("CompressedImage") else "/camera/image_raw"
    topics = {}

    def add(name, type_, t, data):
        topics.setdefault(name, (type_, []))[1].append((int(round(t * 1e9)), bytes(data)))

    if calib:
        h, w = cv2.imread(str(images[0]), cv2.IMREAD_GRAYSCALE).shape
        add(camera_namespace(topic) + "/camera_info", "sensor_msgs/msg/CameraInfo", 0.005,
            camera_info_message(w, h, calib))
    for i, path in enumerate(images):
        data, type_ = image_message(path, encoding, float(i), step)
        add(topic, type_, i + 0.01, data)
        if extra_image_topic:
            add(extra_image_topic, "sensor_msgs/msg/Image", i + 0.01, image_message(path, "mono8", float(i))[0])
        if i < len(poses):
            add("/odom", "nav_msgs/msg/Odometry", i + 0.01, odometry_message(float(i), poses[i]))
    order = sorted((t, k, name) for name, (_, msgs) in topics.items() for k, (t, _) in enumerate(msgs))
    return topics, [(name, topics[name][1][k]) for _, k, name in order]


# ---- MCAP (https://mcap.dev/spec)
MAGIC = b"\x89MCAP0\r\n"


def record(op, body):
    return struct.pack("<BQ", op, len(body)) + body


def mstr(s):
    raw = s.encode()
    return struct.pack("<I", len(raw)) + raw


def crc32(b):
    import zlib
    return zlib.crc32(b) & 0xFFFFFFFF


def write_mcap(seq, out, compression="none", summary=True, chunk_bytes=200000, **kw):
    if compression == "lz4" and not HAVE_LZ4:
        raise RuntimeError("python3-lz4 is not installed")
    topics, stream = bag_messages(seq, **kw)
    ids = {name: k + 1 for k, name in enumerate(topics)}
    schemas = b"".join(record(0x03, struct.pack("<H", ids[n]) + mstr(topics[n][0]) + mstr("ros2msg") +
                              struct.pack("<I", 0)) for n in topics)
    channels = b"".join(record(0x04, struct.pack("<HH", ids[n], ids[n]) + mstr(n) + mstr("cdr") +
                               struct.pack("<I", 0)) for n in topics)
    f = bytearray(MAGIC + record(0x01, mstr("ros2") + mstr("changedet tests ros2_writer.py")))
    chunk_indexes = []
    pending = []  # (topic, (t, data))

    def flush():
        if not pending:
            return
        body = bytearray(schemas + channels)  # each chunk self-contained, as rosbag2 writes
        index = {}
        for seq_no, (name, (t, data)) in enumerate(pending):
            index.setdefault(ids[name], []).append((t, len(body)))
            body += record(0x05, struct.pack("<HIQQ", ids[name], seq_no, t, t) + data)
        packed = lz4.frame.compress(bytes(body)) if compression == "lz4" else bytes(body)
        start_t, end_t = min(t for _, (t, _) in pending), max(t for _, (t, _) in pending)
        comp = "" if compression == "none" else compression
        chunk = record(0x06, struct.pack("<QQQI", start_t, end_t, len(body), crc32(bytes(body))) + mstr(comp) +
                       struct.pack("<Q", len(packed)) + packed)
        start = len(f)
        f.extend(chunk)
        offsets = b""
        index_start = len(f)
        for cid, entries in index.items():
            offsets += struct.pack("<HQ", cid, len(f))
            e = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
            f.extend(record(0x07, struct.pack("<HI", cid, len(e)) + e))
        chunk_indexes.append(record(0x08, struct.pack("<QQQQ", start_t, end_t, start, len(chunk)) +
                                    struct.pack("<I", len(offsets)) + offsets +
                                    struct.pack("<Q", len(f) - index_start) + mstr(comp) +
                                    struct.pack("<QQ", len(packed), len(body))))
        pending.clear()

    size = 0
    for item in stream:
        pending.append(item)
        size += len(item[1][1])
        if size >= chunk_bytes:
            flush()
            size = 0
    flush()
    f.extend(record(0x0F, struct.pack("<I", 0)))
    summary_start = 0
    if summary:
        summary_start = len(f)
        f.extend(schemas + channels + b"".join(chunk_indexes))
    f.extend(record(0x02, struct.pack("<QQI", summary_start, 0, 0)) + MAGIC)
    pathlib.Path(out).write_bytes(bytes(f))


# ---- rosbag2 SQLite
def write_db3(seq, out, page_size=4096, **kw):
    topics, stream = bag_messages(seq, **kw)
    out = pathlib.Path(out)
    if out.exists():
        out.unlink()
    db = sqlite3.connect(str(out))
    db.execute(f"PRAGMA page_size={int(page_size)}")
    db.executescript("""
        CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
        CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL, metadata TEXT NOT NULL);
        CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                            serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
        CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL,
                              data BLOB NOT NULL);
        CREATE INDEX timestamp_idx ON messages (timestamp ASC);
    """)
    ids = {}
    for k, (name, (type_, _)) in enumerate(topics.items()):
        ids[name] = k + 1
        db.execute("INSERT INTO topics VALUES (?, ?, ?, 'cdr', '')", (k + 1, name, type_))
    db.executemany("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)",
                   [(ids[name], t, data) for name, (t, data) in stream])
    db.commit()
    db.close()


def write_folder(seq, out_dir, storage="mcap", **kw):
    """A rosbag2 bag folder: metadata.yaml and one storage file."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = f"{out_dir.name}_0.{'mcap' if storage == 'mcap' else 'db3'}"
    (write_mcap if storage == "mcap" else write_db3)(seq, out_dir / name, **kw)
    (out_dir / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 5\n"
        f"  storage_identifier: {'mcap' if storage == 'mcap' else 'sqlite3'}\n"
        f"  relative_file_paths:\n    - {name}\n")


def write_seeds(kind, out_dir):
    """Tiny bags (< 8 KB) of two 16x12 images for the fuzz corpus (fuzz_mcap / fuzz_db3 input:
    an options byte, then the file)."""
    import tempfile
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        seq = seed_folder(tmp)
        if kind == "mcap":
            cases = [("mono8", "none", True), ("bgr8", "lz4", True), ("file", "none", False), ("rgb8", "lz4", False)]
            for k, (enc, comp, summary) in enumerate(cases):
                f = pathlib.Path(tmp) / "seed.mcap"
                write_mcap(seq, f, compression=comp, summary=summary, chunk_bytes=400, encoding=enc)
                (out_dir / f"{enc}_{comp}_{'summary' if summary else 'scan'}.seed").write_bytes(
                    bytes([k % 2]) + f.read_bytes())
        else:
            for k, enc in enumerate(["mono8", "file"]):
                f = pathlib.Path(tmp) / "seed.db3"
                write_db3(seq, f, encoding=enc, page_size=512)  # small seeds
                (out_dir / f"{enc}.seed").write_bytes(bytes([k % 2]) + f.read_bytes())


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write", help="write a sequence folder into a ROS 2 bag")
    w.add_argument("seq")
    w.add_argument("out")
    w.add_argument("--encoding", default="file")
    w.add_argument("--compression", default="none", choices=["none", "lz4"])
    w.add_argument("--no-summary", action="store_true")
    w.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"], help="for a folder OUT")
    w.add_argument("--frames", type=int)
    w.add_argument("--extra-image-topic")
    w.add_argument("--chunk-bytes", type=int, default=200000)
    s = sub.add_parser("seeds", help="write the fuzz seeds")
    s.add_argument("kind", choices=["mcap", "db3"])
    s.add_argument("out_dir")
    a = ap.parse_args(argv)
    if a.cmd == "seeds":
        write_seeds(a.kind, a.out_dir)
        return 0
    kw = dict(encoding=a.encoding, frames=a.frames, extra_image_topic=a.extra_image_topic)
    if a.out.endswith(".db3"):
        write_db3(a.seq, a.out, **kw)
    elif a.out.endswith(".mcap"):
        write_mcap(a.seq, a.out, compression=a.compression, summary=not a.no_summary, chunk_bytes=a.chunk_bytes, **kw)
    else:
        write_folder(a.seq, a.out, a.storage, **kw)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
