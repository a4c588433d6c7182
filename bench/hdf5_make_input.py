"""Writes the input of the HDF5 ingest benchmark (bench/hdf5_bench.sh) with h5py: one
LIBERO-style file of DEMOS demos, 120 steps each, two 128x128 cameras stored upside down
(gzip, one frame a chunk, as LIBERO's create_dataset.py writes them), ee_pos / ee_ori /
gripper_states, actions, problem_info and env_args (control_freq 20). Frames are a moving
gradient with noise, so gzip and JPEG see texture rather than flat colour.

usage: python hdf5_make_input.py DEMOS OUT.hdf5
"""
import json
import sys

import h5py
import numpy as np

demos, path = int(sys.argv[1]), sys.argv[2]
rng = np.random.default_rng(0)
T, S = 120, 128
yy, xx = np.mgrid[0:S, 0:S]
with h5py.File(path, "w") as f:
    d = f.create_group("data")
    d.attrs["problem_info"] = json.dumps({"language_instruction": "open the top drawer of the cabinet"})
    d.attrs["env_args"] = json.dumps({"env_name": "bench", "env_kwargs": {"control_freq": 20}})
    d.attrs["bddl_file_name"] = "bench.bddl"
    for i in range(demos):
        g = d.create_group(f"demo_{i}")
        o = g.create_group("obs")
        frames = np.empty((T, S, S, 3), dtype=np.uint8)
        for t in range(T):
            base = np.stack([(xx + t) % 256, (yy * 2 + i) % 256, (xx + yy + 3 * t) % 256], axis=-1)
            frames[t] = np.clip(base + rng.integers(-12, 12, (S, S, 3)), 0, 255)
        for cam in ["agentview_rgb", "eye_in_hand_rgb"]:
            o.create_dataset(cam, data=frames[:, ::-1, ::-1], compression="gzip", chunks=(1, S, S, 3))
        o.create_dataset("ee_pos", data=rng.random((T, 3)))
        o.create_dataset("ee_ori", data=rng.random((T, 3)))
        o.create_dataset("gripper_states", data=rng.random((T, 2)))
        g.create_dataset("actions", data=rng.random((T, 7)))
