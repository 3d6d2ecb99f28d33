#!/usr/bin/env python3
"""Writes the STAR-style LeRobot v3.0 fixture with the real writer, `lerobot==0.4.4`
(LeRobotDataset.create / add_frame / save_episode / finalize), so the Rust reader is checked
against the reference implementation's files: parquet data and episode tables, tasks.parquet,
stats.json, two AV1 (libsvtav1) camera videos and one `image` feature stored as PNG bytes in the
parquet. Then adds the STAR sub-task sidecar `meta/subtasks.jsonl` (SPEC 5.1).

Two episodes: 8 frames ("... fast") and 6 frames ("... slowly") at 10 fps. The end effector
follows `motion.py` from (0.4, 0, 0.3) with a yaw rate of 0.1 rad per frame, roll pi: varying
velocity per episode and dimension, the gripper closing and opening again. Cameras show a bar
that moves with the frame index.

Run: /work/venvs/lerobot/bin/python scripts/data/make_lerobot_v30.py
     (venv: pip install lerobot==0.4.4; it brings PyAV with libsvtav1)
"""
import json
import pathlib
import shutil

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

import motion

ROOT = pathlib.Path(__file__).resolve().parents[2] / "datasets" / "lerobot_v30_star"
FPS = 10
SIDE = 64  # SVT-AV1 rejects frames under 64 px

FEATURES = {
    "observation.images.exterior": {"dtype": "video", "shape": (SIDE, SIDE, 3),
                                    "names": ["height", "width", "channels"]},
    "observation.images.wrist": {"dtype": "video", "shape": (SIDE, SIDE, 3),
                                 "names": ["height", "width", "channels"]},
    "observation.images.top": {"dtype": "image", "shape": (32, 32, 3),
                               "names": ["height", "width", "channels"]},
    "observation.state": {"dtype": "float32", "shape": (8,),
                          "names": {"motors": [f"joint_{i}" for i in range(7)] + ["gripper"]}},
    "observation.ee_pose": {"dtype": "float32", "shape": (6,),
                            "names": ["x", "y", "z", "roll", "pitch", "yaw"]},
    "observation.gripper_position": {"dtype": "float32", "shape": (1,), "names": ["gripper"]},
    "action": {"dtype": "float32", "shape": (7,), "names": None},
}

EPISODES = [("pick up the red block and place it in the bowl fast", 8),
            ("pick up the red block and place it in the bowl slowly", 6)]

SUBTASKS = [
    {"episode_index": 0, "subtasks": [
        {"start_frame": 0, "end_frame": 3, "description": "reach the red block",
         "target": {"center": [0.42, 0.0, 0.05], "size": [0.04, 0.04, 0.04]}},
        {"start_frame": 3, "end_frame": 5, "description": "grasp the red block",
         "target": {"center": [0.43, 0.0, 0.05], "size": None}},
        {"start_frame": 5, "end_frame": 8, "description": "place it in the bowl",
         "target": {"center": [0.5, 0.2, 0.1], "size": [0.15, 0.15, 0.08]}, "duration_s": 0.4},
    ]},
    {"episode_index": 1, "subtasks": [
        {"start_frame": 0, "end_frame": 6, "description": "push the block slowly",
         "target": {"center": [0.45, 0.0, 0.05], "size": None}},
    ]},
]


def frame(i, n, view):
    img = np.full((SIDE, SIDE, 3), (30, 60 + 80 * view, 120), np.uint8)
    x = 4 + 6 * i
    img[16:48, x : x + 8] = (240, 220, 30)
    return img


def main():
    if ROOT.exists():
        shutil.rmtree(ROOT)
    ds = LeRobotDataset.create(repo_id="stpi/star_fixture", fps=FPS, features=FEATURES,
                               root=ROOT, robot_type="franka_fr3", use_videos=True)
    for e, (task, n) in enumerate(EPISODES):
        for i in range(n):
            grip = motion.gripper(i, n)
            ee = motion.pose(e, i)
            ds.add_frame({
                "observation.images.exterior": frame(i, n, 0),
                "observation.images.wrist": frame(i, n, 1),
                "observation.images.top": frame(i, n, 2)[::2, ::2].copy(),
                "observation.state": np.array(motion.joints(i) + [grip], np.float32),
                "observation.ee_pose": np.array(ee, np.float32),
                "observation.gripper_position": np.array([grip], np.float32),
                "action": np.zeros(7, np.float32),
                "task": task,
            })
        ds.save_episode()
    ds.finalize()
    with open(ROOT / "meta" / "subtasks.jsonl", "w") as f:
        for line in SUBTASKS:
            f.write(json.dumps(line) + "\n")
    for p in sorted(ROOT.rglob("*")):
        if p.is_file():
            print(p.stat().st_size, p.relative_to(ROOT))


if __name__ == "__main__":
    main()
