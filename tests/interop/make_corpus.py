"""Writes the ROS "generality corpus": small one-episode logs written by the real writers
from PyPI, plus expected.json, what a correct ingest must produce for each log.

    python3 -m venv /tmp/corpus-venv
    /tmp/corpus-venv/bin/pip install -r tests/interop/corpus-requirements.txt
    /tmp/corpus-venv/bin/python tests/interop/make_corpus.py           # (re)writes the corpus
    /tmp/corpus-venv/bin/python tests/interop/make_corpus.py --check   # reads it back

Writers:
- W1 `mcap_ros2.writer.Writer` (mcap-ros2-support) -> `w1_*.mcap`, varying chunking,
  compression (zstd / lz4 / none) and whether the file has a summary section.
- W2 `rosbags.rosbag2.Writer` -> `w2_sqlite3_*` and `w2_mcap_*` bag folders
  (metadata.yaml + .db3 / .mcap), messages serialized by the rosbags Humble typestore.
- W3 `rosbags.rosbag1.Writer` -> `w3_*.bag` ROS 1 bags (rosbag format 2.0), uncompressed,
  bz2 or lz4 chunks (16 KiB, so 2-4 a bag), messages in ROS 1 serialization by the rosbags
  Noetic typestore (a Header with seq = the message's index on its topic).

Every camera frame shows four flat quadrants (top-left red, top-right green, bottom-left
blue, bottom-right white) and a 2x2 grey marker that moves along the horizontal centre line.
Two logs (`*_two_cameras*`) add a second camera, /wrist/image_raw[/compressed], whose frames
are solid yellow, with the same header stamps as the first camera (log_time 1 ms later).
Timing: header.stamp = T0 + k/rate (+ seeded +-3 ms jitter on camera stamps where chosen);
log_time = stamp + 5 ms (camera) or + 1 ms (everything else); messages in log_time order.
Run from anywhere; the default output folder is crates/grifdata-testdata/data/corpus.
"""

import argparse
import hashlib
import io
import json
import math
import pathlib
import shutil
import sys
from functools import partial

import numpy as np
from PIL import Image as PILImage

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "crates/grifdata-testdata/data/gen"))
from ros2_msgdefs import full_msgdef  # noqa: E402

import mcap.writer as mcap_writer_mod  # noqa: E402
import mcap_ros2.writer as ros2_writer_mod  # noqa: E402
from mcap.writer import CompressionType, IndexType  # noqa: E402
from rosbags.rosbag1 import Writer as Bag1Writer  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as BagWriter  # noqa: E402
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

DEFAULT_OUT = REPO / "crates/grifdata-testdata/data/corpus"
NS = 1_000_000_000
MS = 1_000_000
T0 = 1_700_000_000 * NS
SIZE = (32, 24)        # width, height of most logs
SMALL = (24, 18)       # raw frames in logs without compression (keeps the corpus small)
JOINT_HZ = 50
CAM_LATENCY = 5 * MS
OTHER_LATENCY = 1 * MS
TICK = 200 * MS  # 5 Hz
JOINTS = [f"joint{i}" for i in range(1, 8)]
RED, GREEN, BLUE, WHITE, GREY = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 255), (128, 128, 128)
YELLOW = (255, 255, 0)
TS = get_typestore(Stores.ROS2_HUMBLE)
TS1 = get_typestore(Stores.ROS1_NOETIC)

WRITER_VERSIONS = {"mcap-ros2-support": "0.6.0", "rosbags": "0.11.9"}
WRITER_NAMES = {"w1": "mcap-ros2-support", "w2": "rosbags", "w3": "rosbags.rosbag1"}
CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}

# ---------------------------------------------------------------------------
# The matrix. Fields: name, writer (w1/w2), storage, topic, msg (raw/comp), encoding or format,
# hz, jitter, drop, duration_s, [chunked, compression, summary] (W1), instruction source,
# action source, action rate, extra cameras ((topic, msg, enc, solid rgb), after the first one).
# ---------------------------------------------------------------------------
INSTRUCTIONS = iter([
    "put the red cup in the sink",
    "pick up the green block",
    "place the blue bowl on the plate",
    "open the top drawer",
    "close the microwave door",
    "stack the yellow cube on the red cube",
    "move the spoon to the left of the pot",
    "wipe the table with the sponge",
    "put the banana in the basket",
    "turn the faucet handle to the right",
    "push the toy car forward",
    "hang the towel on the hook",
    "pour the beans into the bowl",
    "fold the cloth in half",
    "put the marker in the cup",
    "lift the lid off the pot",
    "slide the book to the edge of the table",
    "put the carrot on the cutting board",
    "put the pear on the plate",
    "place the lemon next to the jar",
    # W3 (ROS 1 bags), appended so the logs above keep theirs
    "put the apple in the bowl",
    "push the red button",
    "pick up the sponge",
    # appended for later rows (earlier rows keep theirs)
    "put the left cup on the right plate",
    "hand the sponge from the left gripper to the right",
    "move the bowl to the back of the table",
    "push the red block to the left",
])


def L(name, writer, storage, topic, msg, enc, hz, *, jitter=False, drop=False, dur=2.0,
      chunked=None, compression=None, summary=None, instr="none", action="state_deltas",
      action_hz=10, layout=True, size=SIZE, extra=(), joints="one_arm", files=1):
    return dict(name=name, writer=writer, storage=storage, topic=topic, msg=msg, enc=enc, hz=hz,
                jitter=jitter, drop=drop, dur=dur, chunked=chunked, compression=compression,
                summary=summary, instr_from=instr, instruction=next(INSTRUCTIONS) if instr != "none" else None,
                action=action, action_hz=action_hz, layout=layout, size=size,
                extra=[dict(topic=t, msg=m, enc=e, solid=tuple(c)) for t, m, e, c in extra],
                joints=joints, files=files)


CC = "/camera/color/image_raw"
CCC = "/camera/color/image_raw/compressed"
HIGH = "/cam_high/image_raw/compressed"
WRIST = "/wrist/image_raw"
WRISTC = "/wrist/image_raw/compressed"
FRONT = "/front_camera/image"
BJ, RJ, BP = "bgr8; jpeg compressed bgr8", "rgb8; jpeg compressed bgr8", "bgr8; png compressed bgr8"

MATRIX = [
    # --- W1: mcap-ros2-support ------------------------------------------------------------
    L("w1_raw_rgb8_zstd_chunked.mcap", "w1", "mcap", CC, "raw", "rgb8", 10,
      chunked=True, compression="zstd", summary=True, instr="topic", action="array"),
    L("w1_raw_bgr8_lz4_chunked.mcap", "w1", "mcap", WRIST, "raw", "bgr8", 15, jitter=True, dur=2.1,
      chunked=True, compression="lz4", summary=True, instr="metadata", action="twist"),
    L("w1_raw_mono8_unchunked.mcap", "w1", "mcap", FRONT, "raw", "mono8", 10, size=SMALL,
      chunked=False, compression="none", summary=True, action="joint_commands"),
    L("w1_raw_rgba8_chunked_uncompressed_nosummary.mcap", "w1", "mcap", CC, "raw", "rgba8", 10, dur=1.95, size=SMALL,
      chunked=True, compression="none", summary=False, instr="topic"),
    L("w1_raw_bgra8_zstd_nosummary.mcap", "w1", "mcap", WRIST, "raw", "bgra8", 10, jitter=True,
      chunked=True, compression="zstd", summary=False, instr="metadata", action="array", action_hz=5,
      layout=False),
    L("w1_raw_rgb8_unchunked_nosummary.mcap", "w1", "mcap", WRIST, "raw", "rgb8", 10, jitter=True, size=SMALL,
      chunked=False, compression="none", summary=False, instr="metadata", action="twist"),
    L("w1_jpeg_zstd_chunked.mcap", "w1", "mcap", CCC, "comp", "jpeg", 30,
      chunked=True, compression="zstd", summary=True, instr="topic", action="twist"),
    L("w1_png_lz4_chunked.mcap", "w1", "mcap", HIGH, "comp", "png", 15, jitter=True,
      chunked=True, compression="lz4", summary=True, action="array", action_hz=5),
    L("w1_jpeg_bgr8fmt_unchunked_nosummary_drop.mcap", "w1", "mcap", HIGH, "comp", BJ, 10, drop=True,
      chunked=False, compression="none", summary=False, instr="metadata", action="joint_commands"),
    L("w1_jpeg_rgb8fmt_lz4_nosummary.mcap", "w1", "mcap", FRONT, "comp", RJ, 30, jitter=True, dur=2.05,
      chunked=True, compression="lz4", summary=False, instr="topic"),
    L("w1_png_bgr8fmt_zstd_chunked.mcap", "w1", "mcap", CCC, "comp", BP, 10,
      chunked=True, compression="zstd", summary=True, instr="metadata", action="array"),
    L("w1_raw_mono8_lz4_chunked_drop.mcap", "w1", "mcap", CC, "raw", "mono8", 10, drop=True, jitter=True,
      chunked=True, compression="lz4", summary=True, instr="topic", action="joint_commands"),
    # --- W2: rosbags, sqlite3 storage -----------------------------------------------------
    L("w2_sqlite3_raw_rgb8", "w2", "sqlite3", CC, "raw", "rgb8", 10, size=SMALL, instr="topic", action="array"),
    L("w2_sqlite3_raw_bgr8", "w2", "sqlite3", WRIST, "raw", "bgr8", 10, jitter=True, size=SMALL, action="twist"),
    L("w2_sqlite3_raw_mono8", "w2", "sqlite3", FRONT, "raw", "mono8", 30, size=SMALL, instr="topic",
      action="joint_commands"),
    L("w2_sqlite3_raw_bgra8", "w2", "sqlite3", WRIST, "raw", "bgra8", 10, dur=1.7, size=SMALL, action="joint_commands"),
    L("w2_sqlite3_jpeg", "w2", "sqlite3", CCC, "comp", "jpeg", 15, instr="topic"),
    L("w2_sqlite3_png_drop", "w2", "sqlite3", HIGH, "comp", "png", 10, drop=True, instr="topic",
      action="array", layout=False),
    L("w2_sqlite3_jpeg_bgr8fmt", "w2", "sqlite3", HIGH, "comp", BJ, 10, jitter=True, dur=1.8, instr="topic",
      action="twist"),
    # --- W2: rosbags, mcap storage --------------------------------------------------------
    L("w2_mcap_raw_rgba8", "w2", "mcap", CC, "raw", "rgba8", 10, size=SMALL, instr="topic", action="twist"),
    L("w2_mcap_jpeg", "w2", "mcap", CCC, "comp", "jpeg", 15, jitter=True, action="array", action_hz=5),
    L("w2_mcap_jpeg_rgb8fmt", "w2", "mcap", FRONT, "comp", RJ, 15, dur=1.95, instr="topic",
      action="joint_commands"),
    L("w2_mcap_raw_bgr8_drop", "w2", "mcap", WRIST, "raw", "bgr8", 10, drop=True, jitter=True, size=SMALL),
    L("w2_mcap_png_zstd", "w2", "mcap", HIGH, "comp", "png", 30, instr="topic", action="array"),
    # --- two cameras (appended last, so the seeds and instructions of the logs above stay put):
    # the first camera shows the quadrants, the second (/wrist..., sorts after /camera...) is
    # solid yellow, same size and header stamps. 7-D /action with the "action" layout label.
    L("w1_two_cameras_jpeg.mcap", "w1", "mcap", CCC, "comp", "jpeg", 10,
      chunked=True, compression="zstd", summary=True, instr="topic", action="array",
      extra=[(WRISTC, "comp", "jpeg", YELLOW)]),
    L("w2_sqlite3_two_cameras", "w2", "sqlite3", CC, "raw", "rgb8", 10, size=SMALL, instr="topic",
      action="array", extra=[(WRIST, "raw", "rgb8", YELLOW)]),
    # --- W3: rosbags.rosbag1, ROS 1 bags (appended last, as above). compression = the chunks'.
    L("w3_raw_rgb8_bz2.bag", "w3", "rosbag1", CC, "raw", "rgb8", 10, size=SMALL,
      chunked=True, compression="bz2", instr="topic", action="array"),
    L("w3_jpeg_lz4.bag", "w3", "rosbag1", CCC, "comp", "jpeg", 15, jitter=True,
      chunked=True, compression="lz4", action="twist"),
    L("w3_raw_bgr8_uncompressed_drop.bag", "w3", "rosbag1", WRIST, "raw", "bgr8", 10, drop=True, size=SMALL,
      chunked=True, compression="none", instr="topic", action="joint_commands"),
    L("w3_two_cameras_raw_lz4.bag", "w3", "rosbag1", CC, "raw", "rgb8", 10, size=SMALL,
      chunked=True, compression="lz4", instr="topic", action="array", extra=[(WRIST, "raw", "rgb8", YELLOW)]),
    # --- shared /joint_states (appended, as above): three publishers on one topic, the left
    # arm, the right arm (every other message in reversed joint order) and a gripper driver
    # at 10 Hz; the state is every name, each value under its own name.
    L("w1_shared_joint_states.mcap", "w1", "mcap", CCC, "comp", "jpeg", 10,
      chunked=True, compression="zstd", summary=True, instr="topic", joints="bimanual"),
    L("w2_sqlite3_shared_joint_states", "w2", "sqlite3", CC, "raw", "rgb8", 10, size=SMALL,
      action="array", joints="bimanual"),
    # --- a bag split in two files (`ros2 bag record --max-bag-duration`): one recording.
    L("w2_mcap_split_two_files", "w2", "mcap", CCC, "comp", "jpeg", 10, dur=2.0, instr="topic",
      action="twist", files=2),
    L("w2_mcap_split_shared_joint_states", "w2", "mcap", CC, "raw", "rgb8", 10, size=SMALL,
      instr="topic", joints="bimanual", files=2),
    # a ROS 1 bag records each publisher as a connection of its own, with its node's callerid
    L("w3_shared_joint_states_bz2.bag", "w3", "rosbag1", CC, "raw", "rgb8", 10, size=SMALL,
      chunked=True, compression="bz2", instr="topic", joints="bimanual"),
]

# The publishers of a "bimanual" /joint_states: (names, rate Hz, stamp offset ns, values at t s).
LEFT = [f"left_joint{i}" for i in range(1, 8)]
RIGHT = [f"right_joint{i}" for i in range(1, 8)]
BIMANUAL = [
    ("/left_arm_driver", LEFT, 50, 0, lambda t: q_at(t)),
    ("/right_arm_driver", RIGHT, 50, 3 * MS, lambda t: [-v - 1.0 for v in q_at(t)]),
    ("/gripper_driver", ["left_gripper"], 10, 7 * MS, lambda t: [0.04 + 0.03 * math.sin(2 * math.pi * t)]),
]

ACTION_TOPIC = {"array": "/action", "twist": "/cmd_vel", "joint_commands": "/joint_commands",
                "state_deltas": None}


# ---------------------------------------------------------------------------
# Content
# ---------------------------------------------------------------------------
def luminance(rgb):
    r, g, b = rgb
    return int(round(0.299 * r + 0.587 * g + 0.114 * b))


def frame_rgb(k, size=SIZE):
    """H x W x 3 uint8: the four quadrants plus a 2x2 grey marker on the centre line."""
    W, H = size
    img = np.zeros((H, W, 3), np.uint8)
    img[: H // 2, : W // 2] = RED
    img[: H // 2, W // 2:] = GREEN
    img[H // 2:, : W // 2] = BLUE
    img[H // 2:, W // 2:] = WHITE
    x = 2 + (2 * k) % (W - 4)
    img[H // 2 - 1: H // 2 + 1, x: x + 2] = GREY
    return img


def raw_bytes(rgb, enc):
    H, W = rgb.shape[:2]
    if enc == "rgb8":
        a = rgb
    elif enc == "bgr8":
        a = rgb[:, :, ::-1]
    elif enc == "rgba8":
        a = np.concatenate([rgb, np.full((H, W, 1), 255, np.uint8)], axis=2)
    elif enc == "bgra8":
        a = np.concatenate([rgb[:, :, ::-1], np.full((H, W, 1), 255, np.uint8)], axis=2)
    elif enc == "mono8":
        f = rgb.astype(np.float64)
        a = np.round(0.299 * f[:, :, 0] + 0.587 * f[:, :, 1] + 0.114 * f[:, :, 2]).astype(np.uint8)
    else:
        raise ValueError(enc)
    return np.ascontiguousarray(a).tobytes()


def compressed_bytes(rgb, fmt):
    out = io.BytesIO()
    if "png" in fmt:
        PILImage.fromarray(rgb, "RGB").save(out, "PNG")
    else:
        PILImage.fromarray(rgb, "RGB").save(out, "JPEG", quality=95)
    return out.getvalue()


def q_at(t):
    """Joint positions (rad) at t seconds after T0: slow smooth sinusoids."""
    return [0.4 * math.sin(2 * math.pi * 0.25 * t + 0.6 * i) + 0.1 * i for i in range(7)]


def qd_at(t):
    return [0.4 * 2 * math.pi * 0.25 * math.cos(2 * math.pi * 0.25 * t + 0.6 * i) for i in range(7)]


def stamp(t_ns):
    return {"sec": int(t_ns // NS), "nanosec": int(t_ns % NS)}


def episode(spec, seed):
    """Returns (events, facts). events: (log_time, order, topic, ros_type, dict message)."""
    rng = np.random.default_rng(seed)
    ev = []

    def add(log_time, topic, ros_type, msg):
        ev.append((int(log_time), len(ev), topic, ros_type, msg))

    dur_ns = int(round(spec["dur"] * NS))
    hz = spec["hz"]
    n_cam = int(dur_ns * hz // NS) + 1  # frames k with k/hz <= duration
    drop_k = n_cam // 2 if spec["drop"] else None
    stamps = []
    for k in range(n_cam):
        st = T0 + int(round(k * NS / hz))
        if spec["jitter"]:
            st += int(rng.integers(-3 * MS, 3 * MS + 1))
        if k == drop_k:
            continue
        rgb = frame_rgb(k, spec["size"])
        W, H = spec["size"]

        def add_frame(log_time, topic, kind, enc, img, frame_id):
            header = {"stamp": stamp(st), "frame_id": frame_id}
            if kind == "raw":
                msg = {"header": header, "height": H, "width": W, "encoding": enc, "is_bigendian": 0,
                       "step": W * CHANNELS[enc], "data": raw_bytes(img, enc)}
                add(log_time, topic, "sensor_msgs/msg/Image", msg)
            else:
                msg = {"header": header, "format": enc, "data": compressed_bytes(img, enc)}
                add(log_time, topic, "sensor_msgs/msg/CompressedImage", msg)

        add_frame(st + CAM_LATENCY, spec["topic"], spec["msg"], spec["enc"], rgb, "camera_color_optical_frame")
        for j, cam in enumerate(spec["extra"]):
            # same header stamp as the first camera, log_time 1 ms later per extra camera
            solid = np.empty((H, W, 3), np.uint8)
            solid[:, :] = cam["solid"]
            add_frame(st + CAM_LATENCY + (j + 1) * MS, cam["topic"], cam["msg"], cam["enc"], solid,
                      cam["topic"].strip("/").split("/")[0] + "_optical_frame")
        stamps.append(st)

    n_j = int(dur_ns * JOINT_HZ // NS) + 1
    state = {}  # name -> [(stamp, value)], for the expected state at tick 0
    if spec["joints"] == "one_arm":
        # /joint_states at 50 Hz, from one tick before T0 to one tick after the episode end
        for k in range(-1, n_j + 1):
            st = T0 + k * (NS // JOINT_HZ)
            t = (st - T0) / NS
            add(st + OTHER_LATENCY, "/joint_states", "sensor_msgs/msg/JointState",
                {"header": {"stamp": stamp(st), "frame_id": ""}, "name": JOINTS,
                 "position": q_at(t), "velocity": qd_at(t), "effort": []})
            for name, v in zip(JOINTS, q_at(t)):
                state.setdefault(name, []).append((st, v))
        assert T0 - NS // JOINT_HZ <= min(stamps) and T0 + n_j * (NS // JOINT_HZ) >= max(stamps)
    else:
        # several publishers share /joint_states, each from one of its periods before T0 to
        # one after the episode end; the right arm reverses its joint order every other message
        for node, names, hz_j, offset, values in BIMANUAL:
            period = NS // hz_j
            for k in range(-1, int(dur_ns * hz_j // NS) + 2):
                st = T0 + k * period + offset
                t = (st - T0) / NS
                v = values(t)
                n = list(names)
                if names is RIGHT and k % 2:
                    n, v = n[::-1], v[::-1]
                # "_publisher": the node, which only a ROS 1 bag records (as a connection's callerid)
                add(st + OTHER_LATENCY, "/joint_states", "sensor_msgs/msg/JointState",
                    {"header": {"stamp": stamp(st), "frame_id": ""}, "name": n,
                     "position": v, "velocity": [], "effort": [], "_publisher": node})
                for name, x in zip(n, v):
                    state.setdefault(name, []).append((st, x))

    # action source
    action = spec["action"]
    n_a = 0
    if action != "state_deltas":
        ahz = spec["action_hz"]
        n_a = int(dur_ns * ahz // NS) + 1
        for k in range(n_a):
            st = T0 + int(round(k * NS / ahz))
            t = (st - T0) / NS
            target = q_at(t + 0.1)
            if action == "array":
                layout = ({"dim": [{"label": "action", "size": 7, "stride": 7}], "data_offset": 0}
                          if spec["layout"] else {"dim": [], "data_offset": 0})
                add(st + OTHER_LATENCY, "/action", "std_msgs/msg/Float64MultiArray",
                    {"layout": layout, "data": [a - b for a, b in zip(target, q_at(t))]})
            elif action == "twist":
                add(st + OTHER_LATENCY, "/cmd_vel", "geometry_msgs/msg/TwistStamped",
                    {"header": {"stamp": stamp(st), "frame_id": "base_link"},
                     "twist": {"linear": {"x": 0.05 * math.sin(t), "y": 0.02 * math.cos(t), "z": -0.01},
                               "angular": {"x": 0.0, "y": 0.0, "z": 0.1 * math.sin(2 * t)}}})
            elif action == "joint_commands":
                add(st + OTHER_LATENCY, "/joint_commands", "sensor_msgs/msg/JointState",
                    {"header": {"stamp": stamp(st), "frame_id": ""}, "name": JOINTS,
                     "position": target, "velocity": [], "effort": []})

    if spec["instr_from"] == "topic":
        add(T0 + 10 * MS, "/task/instruction", "std_msgs/msg/String", {"data": spec["instruction"]})

    ev.sort(key=lambda e: (e[0], e[1]))
    counts = {}
    for e in ev:
        counts[e[2]] = counts.get(e[2], 0) + 1
    frames = (max(stamps) - min(stamps)) // TICK + 1
    # The state at tick 0 (the first camera frame): each name's latest sample at or before it;
    # names in the order their first message was logged.
    tick0 = min(stamps)
    first_logged = {}
    for log_time, _, topic, _, msg in ev:
        if topic == "/joint_states":
            for name in msg["name"]:
                first_logged.setdefault(name, log_time)
    names = sorted(first_logged, key=lambda n: (first_logged[n], list(first_logged).index(n)))
    first_row = {n: max((s for s in state[n] if s[0] <= tick0), key=lambda s: s[0])[1] for n in names}
    return ev, {"counts": counts, "frames": int(frames), "camera_frames": len(stamps),
                "state_names": names, "state_first_row": first_row}


# ---------------------------------------------------------------------------
# W1: mcap-ros2-support
# ---------------------------------------------------------------------------
MCAP_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def write_w1(path, spec, events):
    opts = {"use_chunking": spec["chunked"]}
    if not spec["summary"]:
        # No summary section at all: footer summary_start = 0 (no index, statistics,
        # repeated schemas/channels or summary offsets, and no message indexes after chunks).
        opts.update(repeat_channels=False, repeat_schemas=False, use_statistics=False,
                    use_summary_offsets=False, index_types=IndexType.NONE)
    # mcap_ros2.writer.Writer does not expose these options; it builds mcap.writer.Writer
    # through its module-level name, so bind them there while constructing it.
    original = ros2_writer_mod.McapWriter
    ros2_writer_mod.McapWriter = partial(mcap_writer_mod.Writer, **opts)
    try:
        with open(path, "wb") as f:
            w = ros2_writer_mod.Writer(f, chunk_size=32 * 1024,
                                       compression=MCAP_COMPRESSION[spec["compression"]])
            schemas, seq = {}, {}
            for log_time, _, topic, ros_type, msg in events:
                if ros_type not in schemas:
                    schemas[ros_type] = w.register_msgdef(ros_type, full_msgdef(ros_type))
                seq[topic] = seq.get(topic, 0) + 1
                msg = {k: v for k, v in msg.items() if k != "_publisher"}
                w.write_message(topic, schemas[ros_type], msg, log_time=log_time,
                                publish_time=log_time, sequence=seq[topic])
            if spec["instr_from"] == "metadata":
                w.add_metadata("episode", {"language_instruction": spec["instruction"]})
            w.finish()
    finally:
        ros2_writer_mod.McapWriter = original


# ---------------------------------------------------------------------------
# W2: rosbags
# ---------------------------------------------------------------------------
def to_rosbags(ros_type, m, ts=TS, seq=0):
    """The rosbags message of `m` in typestore `ts` (a ROS 1 store's Header takes `seq`)."""
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]

    def hdr(h):
        extra = {"seq": seq} if "seq" in Header.__dataclass_fields__ else {}
        return Header(**extra, stamp=Time(sec=h["stamp"]["sec"], nanosec=h["stamp"]["nanosec"]),
                      frame_id=h["frame_id"])

    f64 = partial(np.array, dtype=np.float64)
    if ros_type == "sensor_msgs/msg/Image":
        return T[ros_type](header=hdr(m["header"]), height=m["height"], width=m["width"], encoding=m["encoding"],
                           is_bigendian=m["is_bigendian"], step=m["step"],
                           data=np.frombuffer(m["data"], dtype=np.uint8))
    if ros_type == "sensor_msgs/msg/CompressedImage":
        return T[ros_type](header=hdr(m["header"]), format=m["format"], data=np.frombuffer(m["data"], dtype=np.uint8))
    if ros_type == "sensor_msgs/msg/JointState":
        return T[ros_type](header=hdr(m["header"]), name=list(m["name"]), position=f64(m["position"]),
                           velocity=f64(m["velocity"]), effort=f64(m["effort"]))
    if ros_type == "std_msgs/msg/String":
        return T[ros_type](data=m["data"])
    if ros_type == "std_msgs/msg/Float64MultiArray":
        Dim, Layout = T["std_msgs/msg/MultiArrayDimension"], T["std_msgs/msg/MultiArrayLayout"]
        lay = Layout(dim=[Dim(**d) for d in m["layout"]["dim"]], data_offset=m["layout"]["data_offset"])
        return T[ros_type](layout=lay, data=f64(m["data"]))
    if ros_type == "geometry_msgs/msg/TwistStamped":
        V3, Tw = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Twist"]
        tw = m["twist"]
        return T[ros_type](header=hdr(m["header"]), twist=Tw(linear=V3(**tw["linear"]), angular=V3(**tw["angular"])))
    raise ValueError(ros_type)


def write_w2(path, spec, events):
    if spec["files"] > 1:
        return write_w2_split(path, spec, events)
    plugin = StoragePlugin.SQLITE3 if spec["storage"] == "sqlite3" else StoragePlugin.MCAP
    writer = BagWriter(path, version=8, storage_plugin=plugin)
    if spec["name"].endswith("_zstd"):
        # rosbags' mcap storage with storage compression: zstd chunks
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conns = {}
        for log_time, _, topic, ros_type, msg in events:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, ros_type, typestore=TS)
            writer.write(conns[topic], log_time, TS.serialize_cdr(to_rosbags(ros_type, msg), ros_type))


def write_w2_split(path, spec, events):
    """A bag split in `files` parts, as `ros2 bag record --max-bag-duration` leaves it: each
    part is written by rosbags as a bag of its own (messages by log time, cut at equal spans),
    then the parts' files are put in one folder under one metadata.yaml that lists them in
    order, as rosbag2's writer does (relative_file_paths, files[] with each starting_time)."""
    from ruamel.yaml import YAML
    n = spec["files"]
    start, end = events[0][0], events[-1][0]
    bounds = [start + (end - start + 1) * i // n for i in range(n + 1)]
    parts = []
    path.mkdir()
    for i in range(n):
        part = [e for e in events if bounds[i] <= e[0] < bounds[i + 1] or (i == n - 1 and e[0] == end)]
        tmp = path.parent / f".{path.name}_{i}"
        writer = BagWriter(tmp, version=8, storage_plugin=StoragePlugin.MCAP)
        with writer:
            conns = {}
            for log_time, _, topic, ros_type, msg in part:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, ros_type, typestore=TS)
                writer.write(conns[topic], log_time, TS.serialize_cdr(to_rosbags(ros_type, msg), ros_type))
        name = f"{path.name}_{i}.mcap"
        (tmp / f"{tmp.name}.mcap").rename(path / name)
        yaml = YAML(typ="safe")
        info = yaml.load((tmp / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        shutil.rmtree(tmp)
        info["files"][0]["path"] = name
        parts.append(info)
    topics = {}
    for info in parts:
        for t in info["topics_with_message_count"]:
            key = t["topic_metadata"]["name"]
            if key in topics:
                topics[key]["message_count"] += t["message_count"]
            else:
                topics[key] = dict(t)
    first = parts[0]
    last_end = max(p["starting_time"]["nanoseconds_since_epoch"] + p["duration"]["nanoseconds"] for p in parts)
    begin = first["starting_time"]["nanoseconds_since_epoch"]
    merged = {"rosbag2_bagfile_information": {
        "version": first["version"],
        "storage_identifier": "mcap",
        "relative_file_paths": [p["files"][0]["path"] for p in parts],
        "duration": {"nanoseconds": last_end - begin},
        "starting_time": {"nanoseconds_since_epoch": begin},
        "message_count": sum(p["message_count"] for p in parts),
        "topics_with_message_count": list(topics.values()),
        "compression_format": "",
        "compression_mode": "",
        "files": [p["files"][0] for p in parts],
        "custom_data": None,
        "ros_distro": "rosbags",
    }}
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    with open(path / "metadata.yaml", "w") as f:
        yaml.dump(merged, f)


# ---------------------------------------------------------------------------
# W3: rosbags.rosbag1
# ---------------------------------------------------------------------------
BAG1_COMPRESSION = {"bz2": Bag1Writer.CompressionFormat.BZ2, "lz4": Bag1Writer.CompressionFormat.LZ4}


def write_w3(path, spec, events):
    writer = Bag1Writer(path)
    if spec["compression"] != "none":
        writer.set_compression(BAG1_COMPRESSION[spec["compression"]])
    writer.chunk_threshold = 16 * 1024  # several chunks, so a bag cut short keeps some
    with writer:
        conns, seq = {}, {}
        for log_time, _, topic, ros_type, msg in events:
            node = msg.get("_publisher")
            if (topic, node) not in conns:
                conns[topic, node] = writer.add_connection(topic, ros_type, typestore=TS1, callerid=node)
            k = seq[topic] = seq.get(topic, -1) + 1
            writer.write(conns[topic, node], log_time,
                         TS1.serialize_ros1(to_rosbags(ros_type, msg, TS1, k), ros_type))


def bag1_chunks(path):
    """(chunk count, set of chunk compressions) of a ROS 1 bag, by walking its records."""
    data = pathlib.Path(path).read_bytes()
    assert data.startswith(b"#ROSBAG V2.0\n")
    pos, chunks, comps = 13, 0, set()
    while pos < len(data):
        hlen = int.from_bytes(data[pos:pos + 4], "little")
        header, pos = data[pos + 4:pos + 4 + hlen], pos + 4 + hlen
        fields, i = {}, 0
        while i < len(header):
            flen = int.from_bytes(header[i:i + 4], "little")
            name, _, value = header[i + 4:i + 4 + flen].partition(b"=")
            fields[name], i = value, i + 4 + flen
        dlen = int.from_bytes(data[pos:pos + 4], "little")
        pos += 4 + dlen
        if fields.get(b"op") == b"\x05":
            chunks += 1
            comps.add(fields[b"compression"].decode())
    return chunks, comps


# ---------------------------------------------------------------------------
def expected_quadrants(spec):
    q = {"top_left": RED, "top_right": GREEN, "bottom_left": BLUE, "bottom_right": WHITE}
    if spec["msg"] == "raw" and spec["enc"] == "mono8":
        q = {k: (luminance(v),) * 3 for k, v in q.items()}
    return {k: list(v) for k, v in q.items()}


def generate(out):
    out = pathlib.Path(out)
    if out.exists():
        for p in sorted(out.iterdir()):
            if p.name == "README.md":
                continue
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    logs = []
    for i, spec in enumerate(MATRIX):
        events, facts = episode(spec, seed=1000 + i)
        path = out / spec["name"]
        if spec["writer"] == "w1":
            write_w1(path, spec, events)
        elif spec["writer"] == "w3":
            write_w3(path, spec, events)
        else:
            write_w2(path, spec, events)
        w1 = spec["writer"] in ("w1", "w3")
        logs.append({
            "path": spec["name"],
            "writer": WRITER_NAMES[spec["writer"]],
            "storage": spec["storage"],
            "camera_topic": spec["topic"],
            "camera_message": "Image" if spec["msg"] == "raw" else "CompressedImage",
            "encoding": spec["enc"],
            "camera_hz": spec["hz"],
            "jitter": spec["jitter"],
            "dropped_frame": spec["drop"],
            "chunked": spec["chunked"] if w1 else None,
            "compression": spec["compression"] if w1 else None,
            "summary": spec["summary"] if w1 else None,
            "instruction": spec["instruction"],
            "instruction_from": spec["instr_from"],
            "action_from": spec["action"],
            "action_topic": ACTION_TOPIC[spec["action"]],
            "episodes": 1,
            "frames": facts["frames"],
            "quadrants": expected_quadrants(spec),
            # further cameras after camera_topic (topics sort after it); [] for one-camera logs
            "extra_cameras": [{"topic": c["topic"], "solid": list(c["solid"])} for c in spec["extra"]],
            # beyond the schema sketch: per-topic message counts, for the read-back check
            "message_counts": facts["counts"],
            # storage files of a bag folder (a split bag has several); 1 for an MCAP file
            "files": spec["files"],
            # the state components in the order their first message was logged, and their
            # values at tick 0 (each name's latest sample at or before the first frame)
            "state_names": facts["state_names"],
            "state_first_row": facts["state_first_row"],
        })
    doc = {"generator": "tests/interop/make_corpus.py", "writers": WRITER_VERSIONS,
           "colour_tolerance": 40, "logs": logs}
    (out / "expected.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


# ---------------------------------------------------------------------------
# Independent read-back
# ---------------------------------------------------------------------------
def decode_rgb(message_type, encoding, height, width, step, data):
    data = bytes(data)
    if message_type == "CompressedImage":
        return np.asarray(PILImage.open(io.BytesIO(data)).convert("RGB"))
    ch = CHANNELS[encoding]
    assert step == width * ch, (step, width, ch)
    a = np.frombuffer(data, np.uint8).reshape(height, width, ch)
    if encoding == "rgb8":
        return a
    if encoding == "bgr8":
        return a[:, :, ::-1]
    if encoding == "rgba8":
        return a[:, :, :3]
    if encoding == "bgra8":
        return a[:, :, 2::-1]
    if encoding == "mono8":
        return np.repeat(a, 3, axis=2)
    raise ValueError(encoding)


def quadrant_error(rgb, quads):
    h, w = rgb.shape[:2]
    centres = {"top_left": (h // 4, w // 4), "top_right": (h // 4, 3 * w // 4),
               "bottom_left": (3 * h // 4, w // 4), "bottom_right": (3 * h // 4, 3 * w // 4)}
    return max(int(np.max(np.abs(rgb[y, x].astype(int) - np.array(quads[k])))) for k, (y, x) in centres.items())


def read_mcap(path, want_summary):
    """Yields (topic, schema_name, log_time, decoded) with the python `mcap` reader."""
    from mcap.reader import NonSeekingReader, make_reader
    from mcap_ros2.decoder import DecoderFactory
    f = open(path, "rb")
    if want_summary:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None, "summary expected"
    else:
        reader = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
    msgs = [(c.topic, s.name, m.log_time, d) for s, c, m, d in reader.iter_decoded_messages(log_time_order=False)]
    f.close()
    return msgs


def scan_records(path):
    """Chunk count, chunk compressions, metadata records, footer summary_start via StreamReader."""
    from mcap.records import Chunk, Footer, Metadata
    from mcap.stream_reader import StreamReader
    chunks, comps, meta, footer = 0, set(), {}, None
    with open(path, "rb") as f:
        for r in StreamReader(f, skip_magic=False, emit_chunks=True).records:
            if isinstance(r, Chunk):
                chunks += 1
                comps.add(r.compression)
            elif isinstance(r, Metadata):
                meta[r.name] = dict(r.metadata)
            elif isinstance(r, Footer):
                footer = r
    return chunks, comps, meta, footer


def check(out):
    out = pathlib.Path(out)
    doc = json.loads((out / "expected.json").read_text())
    from rosbags.rosbag2 import Reader as BagReader
    failures = 0
    total = 0
    for log in doc["logs"]:
        path = out / log["path"]
        size = sum(p.stat().st_size for p in path.rglob("*")) if path.is_dir() else path.stat().st_size
        total += size
        problems = []
        msgs = []  # (topic, log_time, obj) where obj has attribute or dict access
        types = {}  # topic -> ros type name, as the reader reports it
        meta = {}
        if log["writer"] == "rosbags.rosbag1":
            from rosbags.rosbag1 import Reader as Bag1Reader
            with Bag1Reader(path) as reader:
                for conn, lt, raw in reader.messages():
                    msgs.append((conn.topic, lt, TS1.deserialize_ros1(raw, conn.msgtype)))
                    types[conn.topic] = conn.msgtype
            chunks, comps = bag1_chunks(path)
            if chunks < 2 or comps != {log["compression"]}:
                problems.append(f"chunks={chunks} compression {comps}")
        elif log["writer"] == "mcap-ros2-support":
            decoded = read_mcap(path, log["summary"])
            msgs = [(t, lt, d) for t, _, lt, d in decoded]
            types = {t: s for t, s, _, _ in decoded}
            chunks, comps, meta, footer = scan_records(path)
            if log["chunked"] != (chunks > 0):
                problems.append(f"chunks={chunks}")
            want_comp = {"zstd": "zstd", "lz4": "lz4", "none": ""}[log["compression"]]
            if log["chunked"] and comps != {want_comp}:
                problems.append(f"chunk compression {comps}")
            if log["summary"] != (footer.summary_start != 0):
                problems.append(f"summary_start={footer.summary_start}")
        else:
            with BagReader(path) as reader:
                for conn, lt, raw in reader.messages():
                    msgs.append((conn.topic, lt, TS.deserialize_cdr(raw, conn.msgtype)))
                    types[conn.topic] = conn.msgtype
            if log["storage"] == "mcap":
                # a second, independent reader for the mcap storage
                files = sorted(path.glob("*.mcap"))
                if len(files) != log["files"]:
                    problems.append(f"{len(files)} .mcap files")
                decoded = [m for mc in files for m in read_mcap(mc, True)]
                if len(decoded) != len(msgs):
                    problems.append("mcap reader count differs from rosbags")
                meta = {}
                for mc in files:
                    meta.update(scan_records(mc)[2])
                meta = {k: v for k, v in meta.items() if k != "rosbag2"}
            elif not list(path.glob("*.db3")):
                problems.append("no .db3")
        counts = {}
        for t, _, _ in msgs:
            counts[t] = counts.get(t, 0) + 1
        if counts != log["message_counts"]:
            problems.append(f"counts {counts} != {log['message_counts']}")
        times = [lt for _, lt, _ in msgs]
        if times != sorted(times):
            problems.append("not in log_time order")

        def g(o, k):
            return o[k] if isinstance(o, dict) else getattr(o, k)

        cam = [o for t, _, o in msgs if t == log["camera_topic"]]
        worst = 0
        first_shape = None
        for o in cam:
            rgb = decode_rgb(log["camera_message"], g(o, "encoding") if log["camera_message"] == "Image" else None,
                             g(o, "height") if log["camera_message"] == "Image" else 0,
                             g(o, "width") if log["camera_message"] == "Image" else 0,
                             g(o, "step") if log["camera_message"] == "Image" else 0, g(o, "data"))
            first_shape = first_shape or rgb.shape[:2]
            if log["camera_message"] == "Image" and g(o, "encoding") != log["encoding"]:
                problems.append("encoding")
            if log["camera_message"] == "CompressedImage" and g(o, "format") != log["encoding"]:
                problems.append("format")
            worst = max(worst, quadrant_error(rgb, log["quadrants"]))
        if worst > 8:  # far inside colour_tolerance; JPEG q95 at the centres
            problems.append(f"quadrant error {worst}")
        st = [g(g(g(o, "header"), "stamp"), "sec") * NS + g(g(g(o, "header"), "stamp"), "nanosec") for o in cam]
        frames = (max(st) - min(st)) // TICK + 1
        if frames != log["frames"]:
            problems.append(f"frames {frames}")
        gaps = np.diff(sorted(st))
        if max(gaps) > 500 * MS:
            problems.append("gap > 0.5 s")
        js = [g(g(g(o, "header"), "stamp"), "sec") * NS + g(g(g(o, "header"), "stamp"), "nanosec")
              for t, _, o in msgs if t == "/joint_states"]
        if not (min(js) <= min(st) and max(js) >= max(st)):
            problems.append("joint_states do not cover the camera")
        instr = [g(o, "data") for t, _, o in msgs if t == "/task/instruction"]
        got_from = "topic" if instr else ("metadata" if "episode" in meta else "none")
        got = instr[0] if instr else meta.get("episode", {}).get("language_instruction")
        if got_from != log["instruction_from"] or got != log["instruction"]:
            problems.append(f"instruction {got_from} {got!r}")
        if log["action_topic"] and log["action_topic"] not in counts:
            problems.append("action topic missing")
        if log["action_from"] == "array":
            first = next(o for t, _, o in msgs if t == "/action")
            if len(g(first, "data")) != 7:
                problems.append("action len")
        # further cameras: solid colour on every frame, one frame per first-camera frame, same stamps
        extra_info = ""
        if not isinstance(log.get("extra_cameras"), list):
            problems.append("extra_cameras missing")
        for ec in log.get("extra_cameras") or []:
            if not ec["topic"] > log["camera_topic"]:
                problems.append(f"{ec['topic']} does not sort after {log['camera_topic']}")
            ecam = [o for t, _, o in msgs if t == ec["topic"]]
            kind = {"sensor_msgs/msg/Image": "Image",
                    "sensor_msgs/msg/CompressedImage": "CompressedImage"}.get(types.get(ec["topic"]))
            if kind is None or len(ecam) != len(cam):
                problems.append(f"{ec['topic']}: {len(ecam)} frames of {types.get(ec['topic'])}, want {len(cam)}")
                continue
            ew = 0
            for o in ecam:
                rgb = decode_rgb(kind, g(o, "encoding") if kind == "Image" else None,
                                 g(o, "height") if kind == "Image" else 0,
                                 g(o, "width") if kind == "Image" else 0,
                                 g(o, "step") if kind == "Image" else 0, g(o, "data"))
                if rgb.shape[:2] != first_shape:
                    problems.append(f"{ec['topic']}: size {rgb.shape[:2]} != {first_shape}")
                ew = max(ew, int(np.max(np.abs(rgb.astype(int) - np.array(ec["solid"])))))
            if ew > 8:
                problems.append(f"{ec['topic']}: not solid {ec['solid']} (max |dRGB| {ew})")
            est = [g(g(g(o, "header"), "stamp"), "sec") * NS + g(g(g(o, "header"), "stamp"), "nanosec")
                   for o in ecam]
            if est != st:
                problems.append(f"{ec['topic']}: header stamps differ from {log['camera_topic']}")
            extra_info += f" +{len(ecam)} {ec['topic']} solid |d|={ew}"
        status = "ok" if not problems else "FAIL " + "; ".join(problems)
        failures += bool(problems)
        print(f"{log['path']:50s} {log['writer']:17s} {log['storage']:7s} {len(cam):3d} cam "
              f"{len(msgs):4d} msgs frames={frames:2d} max|dRGB|={worst:2d} {size:7d} B  {status}{extra_info}")
    print(f"{len(doc['logs'])} logs, {total} bytes, {failures} failed")
    return failures


def digest(out):
    out = pathlib.Path(out)
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("*")) if p.is_file()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out", nargs="?", default=str(DEFAULT_OUT))
    ap.add_argument("--check", action="store_true", help="only read the corpus back")
    ap.add_argument("--sha256", action="store_true", help="print sha256 of every file")
    a = ap.parse_args()
    if not a.check:
        generate(a.out)
    if a.sha256:
        for k, v in digest(a.out).items():
            print(v, k)
        return
    sys.exit(1 if check(a.out) else 0)


if __name__ == "__main__":
    main()
