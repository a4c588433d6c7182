"""The Python peer of the HDF5 ingest benchmark (bench/hdf5_bench.sh): a LIBERO converter
of the kind labs run, written competently.

h5py reads one demo at a time (each camera array of the demo whole, as the converters in use
do), the frames are turned upright ([::-1, ::-1], as OpenVLA's regenerate script does),
resized with Pillow LANCZOS to 128x128 when they are another size and encoded as JPEG
quality 90; the state is ee_pos + ee_ori + gripper_states (8-D), the action `actions`; pyarrow
writes one Parquet file per episode (both images as structs, state, action, the index
columns, the task from problem_info). One worker process per demo queue entry, PROCESSES
at once. It computes no statistics and writes no metadata tables, so it does less than
grifdata.

usage: python hdf5_peer.py OUT_DIR PROCESSES FILE.hdf5...
prints: peer_frames=N peer_secs=S peer_frames_per_sec=F peer_peak_rss_MB=M
"""
import io
import json
import os
import resource
import sys
import time
from multiprocessing import Pool

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

SIZE = (128, 128)
CAMERAS = ["agentview_rgb", "eye_in_hand_rgb"]
STATE = ["ee_pos", "ee_ori", "gripper_states"]
IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def encode(frame):
    im = Image.fromarray(np.ascontiguousarray(frame[::-1, ::-1]))
    if im.size != SIZE:
        im = im.resize(SIZE, Image.LANCZOS)
    buf = io.BytesIO()
    im.save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def convert(job):
    path, demo, index, out = job
    with h5py.File(path, "r") as f:
        task = json.loads(f["data"].attrs["problem_info"])["language_instruction"]
        g = f["data"][demo]
        actions = g["actions"][()].astype(np.float32)
        state = np.concatenate([g["obs"][k][()] for k in STATE], axis=1).astype(np.float32)
        columns = {}
        for cam in CAMERAS:
            frames = g["obs"][cam][()]
            columns[f"observation.images.{cam}"] = pa.array(
                [{"bytes": encode(fr), "path": None} for fr in frames], type=IMAGE_TYPE
            )
    t = len(actions)
    columns["observation.state"] = pa.array(list(state), type=pa.list_(pa.float32(), state.shape[1]))
    columns["action"] = pa.array(list(actions), type=pa.list_(pa.float32(), actions.shape[1]))
    columns["episode_index"] = pa.array([index] * t, type=pa.int64())
    columns["frame_index"] = pa.array(range(t), type=pa.int64())
    columns["timestamp"] = pa.array([i / 20 for i in range(t)], type=pa.float32())
    columns["task"] = pa.array([task] * t)
    pq.write_table(pa.table(columns), os.path.join(out, f"episode_{index:06d}.parquet"))
    return t


def main():
    out, processes, files = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    os.makedirs(out, exist_ok=True)
    jobs = []
    for path in files:
        with h5py.File(path, "r") as f:
            demos = sorted(f["data"].keys(), key=lambda d: int(d.split("_")[1]))
        for demo in demos:
            jobs.append((path, demo, len(jobs), out))
    start = time.perf_counter()
    with Pool(processes) as pool:
        frames = sum(pool.map(convert, jobs, chunksize=1))
    secs = time.perf_counter() - start
    peak = max(
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
    )
    print(
        f"peer_frames={frames} peer_secs={secs:.2f} peer_frames_per_sec={frames / secs:.1f} "
        f"peer_peak_rss_MB={peak / 1024:.1f}"
    )


if __name__ == "__main__":
    main()
