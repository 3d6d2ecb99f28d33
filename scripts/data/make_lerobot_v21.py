#!/usr/bin/env python3
"""Writes the DROID-ST-style LeRobot v2.1 fixture (the layout of lerobot <= 0.3: one parquet and
one MP4 per episode and camera, JSONL metadata) with pyarrow, using LeRobot's own video encoder
(`lerobot.datasets.video_utils.encode_video_frames`: libsvtav1, yuv420p, g=2, crf=30). Feature
keys follow LeRobot's DROID port. Adds a DROID-ST sidecar keyed by episode_index, and the
bad-input datasets under datasets/bad/ that the tests and `stpi-data check` use.

Two episodes at 15 fps: 6 frames ("put the marker in the cup") and 5 ("wipe the table"); the
end effector follows `motion.py` (varying velocity per episode and dimension, yaw rate
0.05 rad per frame from (0.40, 0.1, 0.3), roll pi; the gripper closes and opens again); a yellow
bar moves 6 px per frame in the exterior camera.

Run: /work/venvs/lerobot/bin/python scripts/data/make_lerobot_v21.py   (lerobot==0.4.4 venv)
"""
import json
import pathlib
import shutil
import tempfile

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image
from lerobot.datasets.video_utils import encode_video_frames

import motion

DATASETS = pathlib.Path(__file__).resolve().parents[2] / "datasets"
ROOT = DATASETS / "lerobot_v21_droid"
BAD = DATASETS / "bad"
FPS = 15
SIDE = 64
CAMERAS = ["observation.images.exterior_1_left", "observation.images.wrist_left"]
EPISODES = [("put the marker in the cup", 6), ("wipe the table", 5)]


def image(i, view):
    img = np.full((SIDE, SIDE, 3), (30, 60 + 80 * view, 120), np.uint8)
    x = 4 + 6 * i
    img[16:48, x : x + 8] = (240, 220, 30)
    return img


def video_info():
    return {"video.height": SIDE, "video.width": SIDE, "video.codec": "av1",
            "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": FPS,
            "video.channels": 3, "has_audio": False}


FEATURES = {
    **{c: {"dtype": "video", "shape": [SIDE, SIDE, 3], "names": ["height", "width", "channel"],
           "info": video_info()} for c in CAMERAS},
    "observation.state.cartesian_position": {"dtype": "float32", "shape": [6],
                                             "names": {"axes": ["x", "y", "z", "roll", "pitch", "yaw"]}},
    "observation.state.gripper_position": {"dtype": "float32", "shape": [1], "names": None},
    "observation.state.joint_position": {"dtype": "float32", "shape": [7], "names": None},
    "action.gripper_position": {"dtype": "float32", "shape": [1], "names": None},
    "action": {"dtype": "float32", "shape": [8], "names": None},
    "language_instruction": {"dtype": "string", "shape": [1], "names": None},
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}

SUBTASKS = [
    {"episode_index": 0, "subtasks": [
        {"start_frame": 0, "end_frame": 3, "description": "grasp the marker",
         "target": {"center": [0.42, 0.1, 0.25], "size": [0.02, 0.12, 0.02]}},
        {"start_frame": 3, "end_frame": 6, "description": "drop it into the cup",
         "target": {"center": [0.5, 0.2, 0.2], "size": None}},
    ]},
    {"episode_index": 1, "subtasks": [
        {"start_frame": 0, "end_frame": 5, "description": "wipe the table",
         "target": {"center": [0.5, 0.0, 0.02], "size": [0.3, 0.2, 0.01]}},
    ]},
]


def columns(ep, task, n, first_index):
    cart = [motion.pose(ep, i, x0=0.40, y0=0.1, rate=0.05) for i in range(n)]
    grip = [motion.gripper(i, n) for i in range(n)]
    joints = [motion.joints(i) for i in range(n)]
    return {
        "observation.state.cartesian_position": pa.array(cart, pa.list_(pa.float32(), 6)),
        "observation.state.gripper_position": pa.array(grip, pa.float32()),
        "observation.state.joint_position": pa.array(joints, pa.list_(pa.float32(), 7)),
        "action.gripper_position": pa.array(grip, pa.float32()),
        "action": pa.array([j + [g] for j, g in zip(joints, grip)], pa.list_(pa.float32(), 8)),
        "language_instruction": pa.array([task] * n),
        "timestamp": pa.array([i / FPS for i in range(n)], pa.float32()),
        "frame_index": pa.array(range(n), pa.int64()),
        "episode_index": pa.array([ep] * n, pa.int64()),
        "index": pa.array(range(first_index, first_index + n), pa.int64()),
        "task_index": pa.array([ep] * n, pa.int64()),
    }


def stats(values):
    a = np.asarray(values, np.float64).reshape(len(values), -1)
    return {"min": a.min(0).tolist(), "max": a.max(0).tolist(), "mean": a.mean(0).tolist(),
            "std": a.std(0).tolist(), "count": [len(a)]}


def encode(frames, path, vcodec="libsvtav1"):
    with tempfile.TemporaryDirectory() as d:
        for i, f in enumerate(frames):
            Image.fromarray(f).save(pathlib.Path(d) / f"frame-{i:06d}.png")
        encode_video_frames(d, path, FPS, vcodec=vcodec, overwrite=True)


def write_jsonl(path, rows):
    with open(path, "w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")


def write_dataset(root, episodes, vcodec="libsvtav1"):
    if root.exists():
        shutil.rmtree(root)
    (root / "meta").mkdir(parents=True)
    index = 0
    ep_lines, stat_lines = [], []
    for ep, (task, n) in enumerate(episodes):
        cols = columns(ep, task, n, index)
        path = root / f"data/chunk-000/episode_{ep:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), path)  # pyarrow's default codec: snappy
        for view, cam in enumerate(CAMERAS):
            encode([image(i, view) for i in range(n)],
                   root / f"videos/chunk-000/{cam}/episode_{ep:06d}.mp4", vcodec)
        ep_lines.append({"episode_index": ep, "tasks": [task], "length": n})
        stat_lines.append({"episode_index": ep, "stats": {
            k: stats(cols[k].to_pylist()) for k in
            ["observation.state.cartesian_position", "observation.state.gripper_position",
             "action", "timestamp"]}})
        index += n
    info = {"codebase_version": "v2.1", "robot_type": "Franka", "total_episodes": len(episodes),
            "total_frames": index, "total_tasks": len(episodes), "total_videos": 2 * len(episodes),
            "total_chunks": 1, "chunks_size": 1000, "fps": FPS,
            "splits": {"train": f"0:{len(episodes)}"},
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
            "features": json.loads(json.dumps(FEATURES))}
    for cam in CAMERAS:
        info["features"][cam]["info"]["video.codec"] = {"libsvtav1": "av1"}.get(vcodec, vcodec)
    (root / "meta/info.json").write_text(json.dumps(info, indent=4))
    write_jsonl(root / "meta/episodes.jsonl", ep_lines)
    write_jsonl(root / "meta/tasks.jsonl",
                [{"task_index": i, "task": t} for i, (t, _) in enumerate(episodes)])
    write_jsonl(root / "meta/episodes_stats.jsonl", stat_lines)


def main():
    write_dataset(ROOT, EPISODES)
    write_jsonl(ROOT / "meta/subtasks.jsonl", SUBTASKS)

    # Bad inputs, each one small dataset with one kind of fault (`stpi-data check` must report
    # every one of them; the tests check each message).
    one = [("wipe the table", 3)]
    write_dataset(BAD / "lerobot_h264", one, vcodec="h264")
    write_dataset(BAD / "lerobot_problems", [("put the marker in the cup", 4), ("wipe the table", 3)])
    root = BAD / "lerobot_problems"
    # episode 0: a NaN pose at frame 2, and sidecar sub-tasks that overlap and run past its
    # 4 frames; episode 1: its parquet file is garbage.
    p = root / "data/chunk-000/episode_000000.parquet"
    t = pq.read_table(p).to_pydict()
    t["observation.state.cartesian_position"][2][1] = float("nan")
    schema = pq.read_schema(p)
    pq.write_table(pa.table(t, schema=schema), p)
    (root / "data/chunk-000/episode_000001.parquet").write_bytes(b"PAR1 this is not parquet")
    # The exterior video of episode 0 is cut in half: frames past the cut cannot be found.
    v = root / "videos/chunk-000/observation.images.exterior_1_left/episode_000000.mp4"
    v.write_bytes(v.read_bytes()[:200])
    write_jsonl(root / "meta/subtasks.jsonl", [
        {"episode_index": 0, "subtasks": [
            {"start_frame": 0, "end_frame": 3, "description": "a"},
            {"start_frame": 2, "end_frame": 6, "description": "b"}]},
        {"episode_index": 1, "subtasks": [{"start_frame": 0, "end_frame": 9, "description": "c"}]},
    ])
    for p in sorted(DATASETS.glob("*lerobot*/**/*")) + sorted(BAD.glob("lerobot*/**/*")):
        if p.is_file():
            print(p.stat().st_size, p.relative_to(DATASETS))


if __name__ == "__main__":
    main()
