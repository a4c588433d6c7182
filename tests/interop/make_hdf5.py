"""Writes the HDF5 fixtures in crates/grifdata-testdata/data/hdf5 with h5py, laid out as the
real writers lay them out (nothing from grifdata takes part):

- aloha_raw/episode_0.hdf5, episode_1.hdf5: tonyzhaozh/act record_sim_episodes.py (sim=True,
  uncompressed (T, H, W, 3) uint8 cameras chunked one frame a chunk, qpos/qvel/action float32).
- aloha_jpeg/episode_0.hdf5: Interbotix/aloha record_episodes.py with COMPRESS=True (JPEG
  quality 50, zero-padded to the longest frame, root attr compress, /compress_len).
- robomimic/low_dim_image.hdf5: robomimic data/demo_N with obs/<key>, actions, rewards, dones,
  data attrs total and env_args (JSON, control_freq 20), images gzip-compressed with shuffle.
- libero/KITCHEN_SCENE1_put_the_black_bowl_on_the_plate_demo.hdf5: LIBERO create_dataset.py,
  data attrs problem_info (JSON language_instruction), bddl_file_name, env_args; demos
  demo_0, demo_2, demo_10 (natural order differs from string order); images stored upside
  down as robosuite renders them; LZF-compressed state arrays.
- bad/: a LIBERO file cut short, and a robomimic file whose demo_1 has no actions.

Every camera frame shows four quadrants: red top-left, green top-right, blue bottom-left,
white bottom-right (as seen upright). State row t of a demo is base + t * 0.01 per component;
action row t is -(base + t * 0.01). Run:
  /tmp/hdf5-venv/bin/python tests/interop/make_hdf5.py
"""

import io
import json
import os
import shutil

import h5py
import numpy as np
from PIL import Image

OUT = os.path.join(os.path.dirname(__file__), "..", "..", "crates", "grifdata-testdata", "data", "hdf5")
W, H = 32, 24


def quadrants(shade=0):
    """An upright HxWx3 RGB frame: red TL, green TR, blue BL, white BR; `shade` dims it."""
    img = np.zeros((H, W, 3), dtype=np.uint8)
    v = 255 - shade
    img[: H // 2, : W // 2] = (v, 0, 0)
    img[: H // 2, W // 2 :] = (0, v, 0)
    img[H // 2 :, : W // 2] = (0, 0, v)
    img[H // 2 :, W // 2 :] = (v, v, v)
    return img


def rows(t, width, base):
    return np.array([[base + i + s * 0.01 for i in range(width)] for s in range(t)], dtype=np.float64)


def aloha(path, t, compress):
    with h5py.File(path, "w", rdcc_nbytes=1024**2 * 2) as root:
        root.attrs["sim"] = True
        if compress:
            root.attrs["compress"] = True
        obs = root.create_group("observations")
        image = obs.create_group("images")
        cams = ["top", "angle"]
        if compress:
            encoded = {}
            for cam in cams:
                frames = []
                for s in range(t):
                    buf = io.BytesIO()
                    Image.fromarray(quadrants(s)).save(buf, format="JPEG", quality=50)
                    frames.append(np.frombuffer(buf.getvalue(), dtype=np.uint8))
                encoded[cam] = frames
            padded = max(len(f) for fs in encoded.values() for f in fs)
            compress_len = np.zeros((len(cams), t), dtype=np.float32)
            for c, cam in enumerate(cams):
                data = np.zeros((t, padded), dtype=np.uint8)
                for s, f in enumerate(encoded[cam]):
                    data[s, : len(f)] = f
                    compress_len[c, s] = len(f)
                image.create_dataset(cam, (t, padded), dtype="uint8", chunks=(1, padded))
                image[cam][...] = data
            root.create_dataset("compress_len", (len(cams), t), dtype="float32")
            root["/compress_len"][...] = compress_len
        else:
            for cam in cams:
                image.create_dataset(cam, (t, H, W, 3), dtype="uint8", chunks=(1, H, W, 3))
                image[cam][...] = np.stack([quadrants(s) for s in range(t)])
        qpos = obs.create_dataset("qpos", (t, 14), dtype="float32")
        qvel = obs.create_dataset("qvel", (t, 14), dtype="float32")
        action = root.create_dataset("action", (t, 14), dtype="float32")
        qpos[...] = rows(t, 14, 0.0)
        qvel[...] = rows(t, 14, 100.0)
        action[...] = -rows(t, 14, 0.0)


def robomimic_like(path, demos, libero, cut=None, drop_actions=None):
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        total = 0
        env_args = {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20, "has_renderer": False}}
        data.attrs["env_args"] = json.dumps(env_args)
        if libero:
            data.attrs["env_name"] = "Libero_Kitchen_Tabletop_Manipulation"
            data.attrs["problem_info"] = json.dumps(
                {
                    "problem_name": "libero_kitchen_tabletop_manipulation",
                    "domain_name": "robosuite",
                    "language_instruction": "put the black bowl on the plate",
                }
            )
            data.attrs["macros_image_convention"] = "opengl"
            data.attrs["bddl_file_name"] = "libero/bddl_files/libero_goal/put_the_black_bowl_on_the_plate.bddl"
            data.attrs["bddl_file_content"] = "(define (problem LIBERO_Kitchen_Tabletop_Manipulation))"
        for name, t in demos:
            ep = data.create_group(name)
            ep.attrs["num_samples"] = t
            ep.attrs["model_file"] = "<mujoco/>"
            obs = ep.create_group("obs")
            k = int(name.split("_")[1])
            upright = np.stack([quadrants(s) for s in range(t)])
            if libero:
                stored = upright[:, ::-1, ::-1]  # robosuite renders upside down (OpenGL origin)
                obs.create_dataset("agentview_rgb", data=stored, compression="gzip", shuffle=True, chunks=(4, H, W, 3))
                obs.create_dataset("eye_in_hand_rgb", data=stored, compression="gzip", chunks=True)
                obs.create_dataset("ee_pos", data=rows(t, 3, k), compression="lzf")
                obs.create_dataset("ee_ori", data=rows(t, 3, 10 + k), compression="lzf")
                obs.create_dataset("gripper_states", data=rows(t, 2, 20 + k), compression="lzf")
                obs.create_dataset("joint_states", data=rows(t, 7, 30 + k), compression="lzf")
                ep.create_dataset("robot_states", data=rows(t, 9, 40 + k))
                ep.attrs["init_state"] = np.zeros(4)
            else:
                # robomimic's extraction flips MuJoCo images upright.
                obs.create_dataset("agentview_image", data=upright, compression="gzip", shuffle=True, chunks=(4, H, W, 3))
                obs.create_dataset("robot0_eye_in_hand_image", data=upright, compression="gzip", chunks=(4, H, W, 3))
                obs.create_dataset("robot0_eef_pos", data=rows(t, 3, k))
                obs.create_dataset("robot0_eef_quat", data=rows(t, 4, 10 + k))
                obs.create_dataset("robot0_gripper_qpos", data=rows(t, 2, 20 + k))
                obs.create_dataset("object", data=rows(t, 10, 50 + k))
                nxt = ep.create_group("next_obs")
                nxt.create_dataset("robot0_eef_pos", data=rows(t, 3, k))
            if name != drop_actions:
                ep.create_dataset("actions", data=-rows(t, 7, k))
            ep.create_dataset("states", data=rows(t, 8, 0))
            ep.create_dataset("rewards", data=np.zeros(t))
            dones = np.zeros(t, dtype=np.int64)
            dones[-1] = 1
            ep.create_dataset("dones", data=dones)
            total += t
        data.attrs["total"] = total
        if libero:
            data.attrs["num_demos"] = len(demos)
        else:
            mask = f.create_group("mask")
            mask.create_dataset("train", data=np.array([n.encode() for n, _ in demos], dtype="S8"))
    if cut is not None:
        size = os.path.getsize(path)
        with open(path, "r+b") as f:
            f.truncate(int(size * cut))


def main():
    if os.path.isdir(OUT):
        shutil.rmtree(OUT)
    for d in ["aloha_raw", "aloha_jpeg", "robomimic", "libero", "bad"]:
        os.makedirs(os.path.join(OUT, d))
    aloha(os.path.join(OUT, "aloha_raw", "episode_0.hdf5"), 12, False)
    aloha(os.path.join(OUT, "aloha_raw", "episode_1.hdf5"), 5, False)
    aloha(os.path.join(OUT, "aloha_jpeg", "episode_0.hdf5"), 12, True)
    robomimic_like(os.path.join(OUT, "robomimic", "lift_image.hdf5"), [("demo_0", 12), ("demo_1", 16), ("demo_2", 10)], False)
    robomimic_like(
        os.path.join(OUT, "libero", "KITCHEN_SCENE1_put_the_black_bowl_on_the_plate_demo.hdf5"),
        [("demo_0", 12), ("demo_10", 14), ("demo_2", 16)],
        True,
    )
    robomimic_like(os.path.join(OUT, "bad", "cut_short.hdf5"), [("demo_0", 8), ("demo_1", 8)], True, cut=0.5)
    robomimic_like(os.path.join(OUT, "bad", "missing_actions.hdf5"), [("demo_0", 6), ("demo_1", 5), ("demo_2", 4)], False, drop_actions="demo_1")


if __name__ == "__main__":
    main()
