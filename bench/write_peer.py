"""The pyarrow peer of the writer benchmark (crates/grifdata-format/benches/write.rs).

Writes the same frames the Rust writer writes, the way lerobot does: one pq.ParquetWriter
per data file, write_table once per episode (one row group each), snappy, dictionary on,
image structs {bytes, path}, fixed_size_list<float>[7] state and action, and the default
columns. It computes no statistics and no metadata tables, so it does less work than
grifdata's writer. Prints frames/s.

usage: python write_peer.py POOL_DIR FRAMES OUT_DIR
"""
import glob
import os
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

pool_dir, frames, out_dir = sys.argv[1], int(sys.argv[2]), sys.argv[3]
pool = [open(p, "rb").read() for p in sorted(glob.glob(os.path.join(pool_dir, "*.jpg")))]
per_episode = 40
episodes = frames // per_episode
limit = 100 * 1_000_000

image_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
vector = pa.list_(pa.field("element", pa.float32()), 7)
schema = pa.schema([
    ("observation.images.cam0", image_type), ("observation.state", vector), ("action", vector),
    ("next.done", pa.bool_()), ("timestamp", pa.float32()), ("frame_index", pa.int64()),
    ("episode_index", pa.int64()), ("index", pa.int64()), ("task_index", pa.int64()),
])

started = time.perf_counter()
file_index, writer, written, index = 0, None, 0, 0
for e in range(episodes):
    if writer is None:
        os.makedirs(os.path.join(out_dir, "data", "chunk-000"), exist_ok=True)
        path = os.path.join(out_dir, "data", "chunk-000", f"file-{file_index:03d}.parquet")
        writer = pq.ParquetWriter(path, schema, compression="snappy", use_dictionary=True)
    n = per_episode
    images = [{"bytes": pool[(e * n + f) % len(pool)], "path": None} for f in range(n)]
    states = np.sin(np.arange(n * 7, dtype=np.float32) * 0.01).reshape(n, 7)
    table = pa.table({
        "observation.images.cam0": pa.array(images, type=image_type),
        "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(states.ravel()), 7),
        "action": pa.FixedSizeListArray.from_arrays(pa.array((states * 0.5).ravel()), 7),
        "next.done": pa.array([f == n - 1 for f in range(n)]),
        "timestamp": pa.array(np.arange(n, dtype=np.float32) / 5),
        "frame_index": pa.array(np.arange(n, dtype=np.int64)),
        "episode_index": pa.array(np.full(n, e, dtype=np.int64)),
        "index": pa.array(np.arange(index, index + n, dtype=np.int64)),
        "task_index": pa.array(np.zeros(n, dtype=np.int64)),
    }, schema=schema)
    writer.write_table(table)
    index += n
    written += sum(len(i["bytes"]) for i in images)
    if written >= limit:
        writer.close()
        writer, written, file_index = None, 0, file_index + 1
if writer is not None:
    writer.close()
secs = time.perf_counter() - started
print(f"peer_frames={index} peer_secs={secs:.2f} peer_frames_per_sec={index / secs:.0f}")
