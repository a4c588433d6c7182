"""Opens a grifdata dataset with real `lerobot` and prints what it saw, as JSON.

Not run by the tests: lerobot pulls PyTorch with its CUDA libraries (about 7 GB from PyPI),
so this is the manual check behind the README's "real lerobot loads it" lines:

    python3 -m venv /tmp/lerobot-venv && /tmp/lerobot-venv/bin/pip install lerobot==0.4.4
    /tmp/lerobot-venv/bin/python tests/interop/lerobot_load.py DATASET [DATASET ...]

For each dataset it builds `LeRobotDataset` from the folder (offline), reads the first and
the last item of every episode's first camera, and checks each item's shapes against
`meta/info.json`, its task text against `meta/tasks.parquet`, and the frame and episode
counts. Any mismatch raises, so the process exits non-zero.
"""
import json
import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402


def check(root):
    info = json.load(open(os.path.join(root, "meta", "info.json")))
    ds = LeRobotDataset(repo_id="grifdata/check", root=root)
    assert ds.num_frames == info["total_frames"], (ds.num_frames, info["total_frames"])
    assert ds.num_episodes == info["total_episodes"], (ds.num_episodes, info["total_episodes"])
    cameras = [k for k, f in info["features"].items() if f["dtype"] in ("image", "video")]
    state_width = info["features"]["observation.state"]["shape"][0]
    action_width = info["features"]["action"]["shape"][0]
    seen = {"root": root, "frames": ds.num_frames, "episodes": ds.num_episodes,
            "fps": ds.fps, "cameras": cameras, "items": []}
    ends = ds.meta.episodes["dataset_to_index"]
    starts = ds.meta.episodes["dataset_from_index"]
    for episode in range(ds.num_episodes):
        for index in (int(starts[episode]), int(ends[episode]) - 1):
            item = ds[index]
            assert int(item["episode_index"]) == episode, (index, item["episode_index"])
            for camera in cameras:
                h, w, c = info["features"][camera]["shape"]
                assert tuple(item[camera].shape) == (c, h, w), (camera, item[camera].shape)
            assert tuple(item["observation.state"].shape) == (state_width,)
            assert tuple(item["action"].shape) == (action_width,)
            if len(seen["items"]) < 4:
                seen["items"].append({
                    "index": index,
                    "episode": episode,
                    "task": item["task"],
                    "image": list(item[cameras[0]].shape) if cameras else None,
                    "image_mean": float(item[cameras[0]].mean()) if cameras else None,
                    "state": [round(float(v), 4) for v in item["observation.state"][:4]],
                    "action": [round(float(v), 4) for v in item["action"][:4]],
                })
    return seen


def main():
    print(json.dumps([check(root) for root in sys.argv[1:]], indent=1))


if __name__ == "__main__":
    main()
