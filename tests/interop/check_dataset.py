"""Loads a grifdata dataset with the tools users use and prints what they saw as JSON.

Run by tests/it/interop_python.rs: python check_dataset.py DATASET
Any failure raises, so the process exits non-zero with a traceback.
"""
import glob
import json
import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")

import datasets  # noqa: E402
import pandas as pd  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

root = sys.argv[1]
info = json.load(open(os.path.join(root, "meta", "info.json")))
out = {"versions": {"pyarrow": pq.__name__ and __import__("pyarrow").__version__,
                    "pandas": pd.__version__, "datasets": datasets.__version__}}

# 1. Every data file reads with pyarrow; row counts add up to info.json.
data_files = sorted(glob.glob(os.path.join(root, "data", "*", "*.parquet")))
rows = 0
for path in data_files:
    table = pq.read_table(path)
    rows += table.num_rows
    state_type = table.schema.field("observation.state").type
    assert str(state_type) == "fixed_size_list<element: float>[7]", state_type
    assert b"huggingface" in table.schema.metadata, table.schema.metadata.keys()
out["data_files"] = len(data_files)
out["rows"] = rows
assert rows == info["total_frames"], (rows, info["total_frames"])

episode_files = sorted(glob.glob(os.path.join(root, "meta", "episodes", "*", "*.parquet")))
episodes = pd.concat([pd.read_parquet(p) for p in episode_files])
out["episodes"] = len(episodes)
assert len(episodes) == info["total_episodes"], (len(episodes), info["total_episodes"])
assert int(episodes["length"].sum()) == info["total_frames"]

# 2. pandas reads the tasks with the task text as the index (what lerobot relies on).
tasks = pd.read_parquet(os.path.join(root, "meta", "tasks.parquet"))
out["tasks_index"] = [str(t) for t in tasks.index]
assert all(isinstance(t, str) for t in tasks.index), tasks.index
assert list(tasks["task_index"]) == list(range(len(tasks))), tasks
assert len(tasks) == info["total_tasks"], (len(tasks), info["total_tasks"])
# lerobot's lookup: tasks.iloc[task_index].name is the task string.
out["task_of_index_0"] = tasks.iloc[0].name

# 3. Hugging Face datasets loads the frames and decodes an image.
ds = datasets.load_dataset("parquet", data_files=data_files, split="train")
out["hf_rows"] = len(ds)
assert len(ds) == info["total_frames"]
first = ds[0]
camera = next(k for k in info["features"] if k.startswith("observation.images."))
image = first[camera]
out["image_type"] = type(image).__name__
out["image_size"] = list(image.size)
out["image_mode"] = image.mode
assert hasattr(image, "size"), type(image)
h, w, _ = info["features"][camera]["shape"]
assert image.size == (w, h), (image.size, (w, h))
out["state_feature"] = str(ds.features["observation.state"])
assert len(first["observation.state"]) == 7

# 4. stats.json has every feature with the ten LeRobot stats.
stats = json.load(open(os.path.join(root, "meta", "stats.json")))
for name in info["features"]:
    assert set(stats[name]) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}, name
out["stats_features"] = len(stats)

print(json.dumps(out))
