"""The Python peer of the RLDS ingest benchmark (bench/rlds_bench.sh): the converter a user
would otherwise write for an RLDS (TFDS TFRecord) dataset folder, competently. The PyPI
`tfrecord` package reads the shards (no TensorFlow), Pillow decodes each step's JPEG (draft
mode), resizes it to 128x128 (LANCZOS) and encodes it as JPEG quality 90, and pyarrow writes
one Parquet file per episode (image struct, state, action and the index columns). One shard
per task on PROCESSES worker processes. It checks no CRC, computes no statistics and writes
no metadata tables, so it does less than grifdata.

usage: python rlds_peer.py OUT_DIR PROCESSES SHARD...
prints: peer_frames=N peer_secs=S peer_frames_per_sec=F peer_peak_rss_MB=M
"""
import io
import os
import resource
import sys
import time
from multiprocessing import Pool

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image
from tfrecord.reader import tfrecord_loader

SIZE = (128, 128)
IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
DESCRIPTION = {
    "steps/observation/image_0": "byte",
    "steps/observation/state": "float",
    "steps/action": "float",
    "steps/language_instruction": "byte",
}


def frame(data):
    im = Image.open(io.BytesIO(data))
    im.draft("RGB", SIZE)
    im = im.convert("RGB").resize(SIZE, Image.LANCZOS)
    out = io.BytesIO()
    im.save(out, format="JPEG", quality=90)
    return out.getvalue()


def convert(task):
    out_dir, shard_index, path = task
    frames = 0
    for e, ex in enumerate(tfrecord_loader(path, None, DESCRIPTION)):
        images = ex["steps/observation/image_0"]
        images = [images] if isinstance(images, bytes) else list(images)
        n = len(images)
        state = np.asarray(ex["steps/observation/state"], np.float32).reshape(n, -1)
        action = np.asarray(ex["steps/action"], np.float32).reshape(n, -1)
        encoded = [{"bytes": frame(b), "path": None} for b in images]
        width = state.shape[1]
        table = pa.table(
            {
                "observation.images.image_0": pa.array(encoded, IMAGE_TYPE),
                "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(state.ravel()), width),
                "action": pa.FixedSizeListArray.from_arrays(pa.array(action.ravel()), action.shape[1]),
                "frame_index": pa.array(np.arange(n), pa.int64()),
                "timestamp": pa.array(np.arange(n) / 5.0, pa.float32()),
                "episode_index": pa.array(np.full(n, shard_index * 100000 + e), pa.int64()),
            }
        )
        pq.write_table(table, os.path.join(out_dir, f"shard{shard_index:05d}-episode{e:06d}.parquet"))
        frames += n
    return frames, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def main():
    out_dir, processes, shards = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    os.makedirs(out_dir, exist_ok=True)
    start = time.monotonic()
    with Pool(processes) as pool:
        results = pool.map(convert, [(out_dir, i, p) for i, p in enumerate(shards)], chunksize=1)
    secs = time.monotonic() - start
    frames = sum(f for f, _ in results)
    rss = max([r for _, r in results] + [resource.getrusage(resource.RUSAGE_SELF).ru_maxrss])
    print(f"peer_frames={frames} peer_secs={secs:.2f} peer_frames_per_sec={frames / secs:.1f} peer_peak_rss_MB={rss / 1024:.0f}")


if __name__ == "__main__":
    main()
