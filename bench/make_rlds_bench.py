"""Writes the input of the RLDS ingest benchmark (bench/rlds_bench.sh): a TFDS folder in the
BridgeData V2 RLDS layout (the fixture writer's JSON, tests/interop/make_rlds.py), shards
written by the PyPI `tfrecord` package, 256x256 JPEG frames (quality 90) of a moving
gradient, 30 steps an episode.

usage: python make_rlds_bench.py OUT_DIR FRAMES SHARDS
"""
import io
import os
import sys

import numpy as np
from PIL import Image

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "interop"))
import make_rlds  # noqa: E402

STEPS = 30


def jpeg(e, t):
    y, x = np.mgrid[0:256, 0:256]
    img = np.stack([(x + 7 * t) % 256, (y + 3 * e) % 256, (x + y) % 256], -1).astype(np.uint8)
    out = io.BytesIO()
    Image.fromarray(img).save(out, format="JPEG", quality=90)
    return out.getvalue()


def main():
    out, frames, shards = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    episodes = max(1, frames // STEPS)
    pool = [jpeg(e, t) for e in range(4) for t in range(STEPS)]
    per = [[] for _ in range(shards)]
    for e in range(episodes):
        d = make_rlds.bridge_episode(e, STEPS)
        d["steps/observation/image_0"] = ([pool[(e % 4) * STEPS + t] for t in range(STEPS)], "byte")
        per[e % shards].append(d)
    make_rlds.write_shards(
        os.path.join(out, "bridge_dataset", "1.0.0"),
        "bridge_dataset",
        {"train": per},
        "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}",
        make_rlds.BRIDGE_FEATURES,
        "1.0.0",
    )
    print(f"{episodes} episodes, {episodes * STEPS} frames in {shards} shards", file=sys.stderr)


if __name__ == "__main__":
    main()
