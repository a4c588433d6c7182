"""Loads `grifdata synth` output with the real Python clients: every MCAP message decoded by
mcap + mcap-ros2-support, every pickle loaded by pickle + numpy. Prints counts as JSON.

usage: python check_synth.py SYNTH_DIR
"""
import glob
import json
import os
import pickle
import sys

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

root = sys.argv[1]
out = {"mcap_files": 0, "messages": 0, "topics": {}, "instructions": 0, "metadata_scenes": 0,
       "trajectories": 0, "pickles": 0, "lang_files": 0, "problems": []}
for path in sorted(glob.glob(os.path.join(root, "mcap", "*", "*.mcap"))):
    out["mcap_files"] += 1
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, ros in reader.iter_decoded_messages():
            out["messages"] += 1
            out["topics"][channel.topic] = out["topics"].get(channel.topic, 0) + 1
            if channel.topic == "/task/instruction":
                out["instructions"] += 1
            if channel.topic.endswith("compressed") and ros.format != "jpeg":
                out["problems"].append(f"{path}: format {ros.format}")
        for record in reader.iter_metadata():
            if "scene" in record.metadata:
                out["metadata_scenes"] += 1
for traj in sorted(glob.glob(os.path.join(root, "bridge_raw", "**", "traj[0-9]*"), recursive=True)):
    out["trajectories"] += 1
    with open(os.path.join(traj, "obs_dict.pkl"), "rb") as f:
        obs = pickle.load(f)
    state = obs["full_state"]
    if not (isinstance(state, np.ndarray) and state.dtype == np.float64 and state.ndim == 2 and state.shape[1] == 7):
        out["problems"].append(f"{traj}: full_state {type(state)} {getattr(state, 'shape', None)}")
    if obs["eef_transform"].shape != (state.shape[0], 4, 4):
        out["problems"].append(f"{traj}: eef_transform {obs['eef_transform'].shape}")
    with open(os.path.join(traj, "policy_out.pkl"), "rb") as f:
        steps = pickle.load(f)
    if len(steps) != state.shape[0] - 1 or steps[0]["actions"].shape != (7,):
        out["problems"].append(f"{traj}: {len(steps)} policy steps for {state.shape[0]} states")
    with open(os.path.join(traj, "agent_data.pkl"), "rb") as f:
        agent = pickle.load(f)
    if agent["traj_ok"] is not True:
        out["problems"].append(f"{traj}: traj_ok {agent['traj_ok']}")
    images = glob.glob(os.path.join(traj, "images0", "im_*.jpg"))
    if len(images) != state.shape[0]:
        out["problems"].append(f"{traj}: {len(images)} images for {state.shape[0]} states")
    out["pickles"] += 3
    out["lang_files"] += int(os.path.exists(os.path.join(traj, "lang.txt")))
print(json.dumps(out))
