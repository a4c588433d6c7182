"""Writes the RLDS (TFDS TFRecord) fixtures in crates/grifdata-testdata/data/rlds/: small
TFDS dataset folders whose shards the PyPI `tfrecord` package writes (its own TFRecord
framing and tf.train.Example protos; no TensorFlow, nothing from grifdata), with
dataset_info.json and features.json written here, modelled on TFDS's robotics dummy data
(tensorflow_datasets/robotics/dummy_data) and the bridge RLDS builder.

    python3 -m venv /tmp/rlds-venv
    /tmp/rlds-venv/bin/pip install -r tests/interop/rlds-requirements.txt
    /tmp/rlds-venv/bin/python tests/interop/make_rlds.py          # (re)writes the fixtures

Datasets (every frame: four flat quadrants, top-left red, top-right green, bottom-left
blue, bottom-right white, 64 wide x 48 high; state[t][j] = 10*e + t + j/10 and
action[t][j] = -(10*e + t) - j/100 for episode e, step t, component j):
- bridge_dataset/1.0.0: the BridgeData V2 RLDS layout (steps/observation/image_0 JPEG,
  observation/state f32[7], action f32[7], language_instruction per step, is_first/
  is_last/is_terminal, reward, discount, episode_metadata/file_path). train: 2 shards
  (`-of-` names) of 2 and 1 episodes (4, 5 and 3 steps); val: 1 shard of 1 episode.
- fractal20220817_data/0.1.0: the RT-1 layout: observation/image PNG with no
  encodingFormat in features.json, observation/base_pose_tool_reached f32[7], an action
  dict (world_vector[3], rotation_delta[3], gripper_closedness_action[1],
  terminate_episode int32[3]) and observation/natural_language_instruction; 1 shard of
  2 episodes (3 and 4 steps).
- language_table/0.1.0: the older shard name `language_table-train.tfrecord-00000`
  (template {SHARD_INDEX}, no -of-), observation/rgb JPEG, observation/
  effector_translation f32[2], action f32[2], observation/instruction int32[512] Unicode
  code points, zero-padded; 1 shard of 2 episodes (3 and 2 steps).
- bad/bridge_dataset/1.0.0: the bridge layout, 3 shards of 3, 2 and 2 episodes (3 steps):
  shard 0's second record has one flipped data byte (its data CRC fails); shard 1 is cut
  inside its second record; shard 2's first episode changes its instruction at step 1.
"""

import io
import json
import os
import sys

import numpy as np
from PIL import Image
from tfrecord import TFRecordWriter, example_pb2

# tfrecord serializes an Example's feature map in the protobuf runtime's hash order, which
# changes from run to run; re-serialized with sorted keys (deterministic=True), the shards
# are the same bytes every run. The framing is still tfrecord's own writer.
_serialize = TFRecordWriter.serialize_tf_example


def _deterministic(datum):
    example = example_pb2.Example()
    example.ParseFromString(_serialize(datum))
    return example.SerializeToString(deterministic=True)


TFRecordWriter.serialize_tf_example = staticmethod(_deterministic)

W, H = 64, 48
ROOT = os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "..", "..", "crates", "grifdata-testdata", "data", "rlds"
)
T = "tensorflow_datasets.core.features."


def frame(fmt):
    img = np.zeros((H, W, 3), np.uint8)
    img[: H // 2, : W // 2] = (255, 0, 0)
    img[: H // 2, W // 2 :] = (0, 255, 0)
    img[H // 2 :, : W // 2] = (0, 0, 255)
    img[H // 2 :, W // 2 :] = (255, 255, 255)
    out = io.BytesIO()
    if fmt == "jpeg":
        Image.fromarray(img).save(out, format="JPEG", quality=90)
    else:
        Image.fromarray(img).save(out, format="PNG")
    return out.getvalue()


def tensor(shape, dtype="float32"):
    return {
        "pythonClassName": T + "tensor_feature.Tensor",
        "tensor": {"shape": {"dimensions": [str(d) for d in shape]}, "dtype": dtype, "encoding": "none"},
    }


def scalar(dtype):
    return {"pythonClassName": T + "scalar.Scalar", "tensor": {"shape": {}, "dtype": dtype, "encoding": "none"}}


def image(fmt):
    spec = {"shape": {"dimensions": [str(H), str(W), "3"]}, "dtype": "uint8"}
    if fmt:
        spec["encodingFormat"] = fmt
    return {"pythonClassName": T + "image_feature.Image", "image": spec}


def text():
    return {"pythonClassName": T + "text_feature.Text", "text": {}}


def fdict(features):
    return {"pythonClassName": T + "features_dict.FeaturesDict", "featuresDict": {"features": features}}


def rlds(step_features, metadata):
    return fdict(
        {
            "steps": {
                "pythonClassName": T + "dataset_feature.Dataset",
                "sequence": {"feature": fdict(step_features), "length": "-1"},
            },
            "episode_metadata": fdict(metadata),
        }
    )


def flags(n):
    return {
        "steps/is_first": ([int(t == 0) for t in range(n)], "int"),
        "steps/is_last": ([int(t == n - 1) for t in range(n)], "int"),
        "steps/is_terminal": ([int(t == n - 1) for t in range(n)], "int"),
        "steps/reward": ([float(t == n - 1) for t in range(n)], "float"),
        "steps/discount": ([1.0] * n, "float"),
    }


def rows(e, n, dim, sign):
    if sign > 0:
        return [10 * e + t + j / 10 for t in range(n) for j in range(dim)]
    return [-(10 * e + t) - j / 100 for t in range(n) for j in range(dim)]


def bridge_episode(e, n, instructions=None):
    instructions = instructions or [f"put the cup in the sink {e}"] * n
    d = {
        "steps/observation/image_0": ([frame("jpeg")] * n, "byte"),
        "steps/observation/state": (rows(e, n, 7, 1), "float"),
        "steps/action": (rows(e, n, 7, -1), "float"),
        "steps/language_instruction": ([s.encode() for s in instructions], "byte"),
        "episode_metadata/file_path": (f"/raw/toykitchen1/put_cup/traj{e}".encode(), "byte"),
    }
    d.update(flags(n))
    return d


BRIDGE_FEATURES = rlds(
    {
        "observation": fdict({"image_0": image("jpeg"), "state": tensor([7])}),
        "action": tensor([7]),
        "language_instruction": text(),
        "is_first": scalar("bool"),
        "is_last": scalar("bool"),
        "is_terminal": scalar("bool"),
        "reward": scalar("float32"),
        "discount": scalar("float32"),
    },
    {"file_path": text()},
)


def write_shards(folder, name, split_shards, template, features, version):
    """split_shards: {split: [[episode dict, ...] per shard]}; returns the shard paths."""
    os.makedirs(folder, exist_ok=True)
    splits, paths = [], []
    for split, shards in split_shards.items():
        n = len(shards)
        for i, episodes in enumerate(shards):
            fname = (
                template.replace("{DATASET}", name)
                .replace("{SPLIT}", split)
                .replace("{FILEFORMAT}", "tfrecord")
                .replace("{SHARD_X_OF_Y}", f"{i:05d}-of-{n:05d}")
                .replace("{SHARD_INDEX}", f"{i:05d}")
            )
            path = os.path.join(folder, fname)
            w = TFRecordWriter(path)
            for ep in episodes:
                w.write(ep)
            w.close()
            paths.append(path)
        size = sum(os.path.getsize(p) for p in paths[-n:])
        splits.append(
            {
                "filepathTemplate": template,
                "name": split,
                "numBytes": str(size),
                "shardLengths": [str(len(s)) for s in shards],
            }
        )
    info = {
        "citation": "",
        "description": f"grifdata test fixture in the {name} layout",
        "fileFormat": "tfrecord",
        "moduleName": f"{name}.dataset_builder",
        "name": name,
        "releaseNotes": {version: "fixture"},
        "splits": splits,
        "version": version,
    }
    with open(os.path.join(folder, "dataset_info.json"), "w") as f:
        json.dump(info, f, indent=2)
    with open(os.path.join(folder, "features.json"), "w") as f:
        json.dump(features, f, indent=2)
    return paths


def main():
    x_of_y = "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}"
    # Bridge.
    write_shards(
        os.path.join(ROOT, "bridge_dataset", "1.0.0"),
        "bridge_dataset",
        {"train": [[bridge_episode(0, 4), bridge_episode(1, 5)], [bridge_episode(2, 3)]], "val": [[bridge_episode(3, 3)]]},
        x_of_y,
        BRIDGE_FEATURES,
        "1.0.0",
    )

    # Fractal (RT-1).
    def fractal_episode(e, n):
        d = {
            "steps/observation/image": ([frame("png")] * n, "byte"),
            "steps/observation/base_pose_tool_reached": (rows(e, n, 7, 1), "float"),
            "steps/observation/natural_language_instruction": ([f"pick coke can {e}".encode()] * n, "byte"),
            "steps/action/world_vector": ([v for t in range(n) for v in rows(e, n, 7, -1)[7 * t : 7 * t + 3]], "float"),
            "steps/action/rotation_delta": ([v for t in range(n) for v in rows(e, n, 7, -1)[7 * t + 3 : 7 * t + 6]], "float"),
            "steps/action/gripper_closedness_action": ([rows(e, n, 7, -1)[7 * t + 6] for t in range(n)], "float"),
            "steps/action/terminate_episode": ([v for t in range(n) for v in ([0, 1, 0] if t < n - 1 else [1, 0, 0])], "int"),
        }
        d.update(flags(n))
        return d

    fractal_features = rlds(
        {
            "observation": fdict(
                {
                    "image": image(None),
                    "base_pose_tool_reached": tensor([7]),
                    "natural_language_instruction": text(),
                }
            ),
            "action": fdict(
                {
                    "world_vector": tensor([3]),
                    "rotation_delta": tensor([3]),
                    "gripper_closedness_action": tensor([1]),
                    "terminate_episode": tensor([3], "int32"),
                }
            ),
            "is_first": scalar("bool"),
            "is_last": scalar("bool"),
            "is_terminal": scalar("bool"),
            "reward": scalar("float32"),
            "discount": scalar("float32"),
        },
        {},
    )
    write_shards(
        os.path.join(ROOT, "fractal20220817_data", "0.1.0"),
        "fractal20220817_data",
        {"train": [[fractal_episode(0, 3), fractal_episode(1, 4)]]},
        x_of_y,
        fractal_features,
        "0.1.0",
    )

    # Language table: code-point instruction, older shard names.
    def lt_episode(e, n):
        words = f"push the red star to the blue cube {e}"
        codes = [ord(c) for c in words] + [0] * (512 - len(words))
        d = {
            "steps/observation/rgb": ([frame("jpeg")] * n, "byte"),
            "steps/observation/effector_translation": (rows(e, n, 2, 1), "float"),
            "steps/observation/instruction": (codes * n, "int"),
            "steps/action": (rows(e, n, 2, -1), "float"),
        }
        d.update(flags(n))
        return d

    lt_features = rlds(
        {
            "observation": fdict(
                {
                    "rgb": image("jpeg"),
                    "effector_translation": tensor([2]),
                    "instruction": tensor([512], "int32"),
                }
            ),
            "action": tensor([2]),
            "is_first": scalar("bool"),
            "is_last": scalar("bool"),
            "is_terminal": scalar("bool"),
            "reward": scalar("float32"),
            "discount": scalar("float32"),
        },
        {},
    )
    write_shards(
        os.path.join(ROOT, "language_table", "0.1.0"),
        "language_table",
        {"train": [[lt_episode(0, 3), lt_episode(1, 2)]]},
        "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_INDEX}",
        lt_features,
        "0.1.0",
    )

    # Bad inputs.
    changes = ["put the cup in the sink 20", "put the spoon in the sink 20", "put the spoon in the sink 20"]
    bad = write_shards(
        os.path.join(ROOT, "bad", "bridge_dataset", "1.0.0"),
        "bridge_dataset",
        {
            "train": [
                [bridge_episode(0, 3), bridge_episode(1, 3), bridge_episode(2, 3)],
                [bridge_episode(10, 3), bridge_episode(11, 3)],
                [bridge_episode(20, 3, changes), bridge_episode(21, 3)],
            ]
        },
        x_of_y,
        BRIDGE_FEATURES,
        "1.0.0",
    )
    # Shard 0: flip one byte inside the second record's data.
    with open(bad[0], "rb") as f:
        data = bytearray(f.read())
    first = int.from_bytes(data[0:8], "little")
    second_start = 8 + 4 + first + 4
    data[second_start + 12 + 40] ^= 0xFF
    with open(bad[0], "wb") as f:
        f.write(data)
    # Shard 1: cut inside the second record.
    with open(bad[1], "rb") as f:
        data = f.read()
    first = int.from_bytes(data[0:8], "little")
    cut = 8 + 4 + first + 4 + 12 + 100
    with open(bad[1], "wb") as f:
        f.write(data[:cut])
    total = 0
    for dirpath, _, files in os.walk(ROOT):
        total += sum(os.path.getsize(os.path.join(dirpath, f)) for f in files)
    print(f"wrote {ROOT} ({total} bytes)", file=sys.stderr)


if __name__ == "__main__":
    main()
