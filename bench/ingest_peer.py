"""The Python peer of the ingest benchmark (benches/ingest.rs).

Does the same job as `grifdata ingest` on one-episode ROS 2 MCAP files, competently:
mcap + mcap-ros2-support to read and decode, the same 5 Hz zero-order-hold rule on header
stamps (only the selected camera frames are decoded), PIL with draft-mode DCT scaling plus
LANCZOS to 128x128, JPEG quality 90, and pyarrow to write one Parquet file per episode
(image struct, 7-D state and action, the index columns). One worker process per core.
It computes no statistics and writes no metadata tables, so it does less than grifdata.

usage: python ingest_peer.py OUT_DIR PROCESSES FILE.mcap...
prints: peer_frames=N peer_secs=S peer_frames_per_sec=F peer_peak_rss_MB=M

With PEER_FRAMES_ONLY=1 it measures instead the peer's own frame ceiling: the kept frames are
read first (untimed), then only PIL's draft decode + LANCZOS resize + JPEG encode runs, on
PROCESSES worker processes (prints peer_frame_ceiling_per_sec=F). No Python ingest can beat
that rate with PIL, and no decoder here is faster than PIL's libjpeg-turbo. PEER_NO_DRAFT=1
decodes at full size instead (Pillow without draft).
"""
import io
import math
import os
import resource
import sys
import time
from multiprocessing import Pool

import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image

CAMERA = "/camera/color/image_raw/compressed"
POSE = "/eef_pose"
TWIST = "/cmd_twist"
GRIPPER = "/gripper_cmd"
PERIOD = 200_000_000
SIZE = (128, 128)

IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
VECTOR = pa.list_(pa.field("element", pa.float32()), 7)


def stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def rpy(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


DRAFT = os.environ.get("PEER_NO_DRAFT") != "1"


def process(data):
    im = Image.open(io.BytesIO(data))
    if DRAFT:
        im.draft("RGB", SIZE)
    im = im.convert("RGB").resize(SIZE, Image.LANCZOS)
    out = io.BytesIO()
    im.save(out, "JPEG", quality=90)
    return out.getvalue()


def latest(samples, t):
    # samples are in time order; linear scan from a cursor kept by the caller is overkill here
    lo, hi = 0, len(samples)
    while lo < hi:
        mid = (lo + hi) // 2
        if samples[mid][0] <= t:
            lo = mid + 1
        else:
            hi = mid
    return samples[max(lo - 1, 0)][1]


def kept_frames(path):
    """The raw JPEG bytes of the camera frames the 5 Hz zero-order hold keeps, in tick order."""
    kept, grid, tick, held = [], None, 0, None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, _channel, _message, ros in reader.iter_decoded_messages(topics=[CAMERA]):
            s = stamp(ros)
            if grid is None:
                grid = s
            while grid + tick * PERIOD < s:
                if held is not None and (not kept or kept[-1] is not held[1]):
                    kept.append(held[1])
                tick += 1
            held = (s, bytes(ros.data))
    while grid + tick * PERIOD <= held[0]:
        if not kept or kept[-1] is not held[1]:
            kept.append(held[1])
        tick += 1
    return kept


FRAMES = []


def process_index(i):
    return len(process(FRAMES[i]))


def frame_ceiling(processes, files):
    FRAMES.extend(b for f in files for b in kept_frames(f))
    with Pool(processes) as pool:  # forked after FRAMES is filled: no copies per task
        pool.map(process_index, range(min(len(FRAMES), 4 * processes)))  # warm up
        start = time.time()
        pool.map(process_index, range(len(FRAMES)), chunksize=16)
        secs = time.time() - start
    print(f"peer_frame_ceiling_frames={len(FRAMES)} peer_frame_ceiling_per_sec={len(FRAMES) / secs:.0f}")


def ingest_file(args):
    path, out_dir = args
    frames = []  # (tick, encoded)
    grid = None
    tick = 0
    held = None
    poses, twists, grippers = [], [], []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, ros in reader.iter_decoded_messages(
            topics=[CAMERA, POSE, TWIST, GRIPPER]
        ):
            topic = channel.topic
            if topic == CAMERA:
                s = stamp(ros)
                if grid is None:
                    grid = s
                while grid + tick * PERIOD < s:
                    if held is not None:
                        if held[2] is None:
                            held[2] = process(held[1])
                        frames.append((tick, held[2]))
                    tick += 1
                held = [s, bytes(ros.data), None]
            elif topic == POSE:
                p = ros.pose.position
                poses.append((stamp(ros), (p.x, p.y, p.z, *rpy(ros.pose.orientation))))
            elif topic == TWIST:
                l, a = ros.twist.linear, ros.twist.angular
                twists.append((stamp(ros), (l.x, l.y, l.z, a.x, a.y, a.z)))
            else:
                grippers.append((message.log_time - 5_000_000, ros.data))
    last = held[0]
    while grid + tick * PERIOD <= last:
        if held[2] is None:
            held[2] = process(held[1])
        frames.append((tick, held[2]))
        tick += 1
    n = len(frames)
    states, actions = [], []
    for k, _ in frames:
        t = grid + k * PERIOD
        g = latest(grippers, t)
        states.append([*latest(poses, t), g])
        actions.append([*latest(twists, t), g])
    table = pa.table(
        {
            "observation.images.image_0": pa.array(
                [{"bytes": b, "path": None} for _, b in frames], type=IMAGE_TYPE
            ),
            "observation.state": pa.array(states, type=VECTOR),
            "action": pa.array(actions, type=VECTOR),
            "next.done": pa.array([i == n - 1 for i in range(n)]),
            "timestamp": pa.array([i / 5 for i in range(n)], type=pa.float32()),
            "frame_index": pa.array(range(n), type=pa.int64()),
        }
    )
    name = os.path.basename(path).replace(".mcap", ".parquet")
    pq.write_table(table, os.path.join(out_dir, name), compression="snappy")
    return n, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def main():
    out_dir, processes, files = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    if os.environ.get("PEER_FRAMES_ONLY") == "1":
        frame_ceiling(processes, files)
        return
    os.makedirs(out_dir, exist_ok=True)
    start = time.time()
    with Pool(processes) as pool:
        results = pool.map(ingest_file, [(f, out_dir) for f in files], chunksize=1)
    secs = time.time() - start
    frames = sum(n for n, _ in results)
    worker_peak_kb = max(r for _, r in results)
    own_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    # One parent plus `processes` workers each at (up to) the largest worker's peak.
    total_mb = (own_kb + processes * worker_peak_kb) / 1024
    print(
        f"peer_frames={frames} peer_secs={secs:.2f} peer_frames_per_sec={frames / secs:.0f} "
        f"peer_peak_rss_MB={total_mb:.0f}"
    )


if __name__ == "__main__":
    main()
