#!/usr/bin/env python3
"""Writes `datasets/lerobot_v30_generic`: a LeRobot v3.0 dataset shaped like most published ones
rather than like DROID or STAR. The end-effector pose and the gripper live inside the vector
`observation.state` (names as `{"motors": [...]}`), `action` is a 7-vector whose names are a plain
list, the cameras are `observation.images.front` / `.wrist`, and there is no sub-task sidecar.

Derived from `datasets/lerobot_v30_star` (written by lerobot==0.4.4) with pyarrow alone: the two
videos and tasks.parquet are copied, the data and episode tables are rewritten with the new
columns (one row group per episode, as LeRobot writes them), stats are recomputed.

  observation.state[0:6] = STAR's observation.ee_pose (x, y, z, roll, pitch, yaw)
  observation.state[6]   = STAR's observation.gripper_position (the measured gripper)
  action[0:6]            = the next frame's pose (the last frame repeats its own)
  action[6]              = the next frame's gripper: the command leads the measurement by a frame

Run: python3 -m venv /work/venvs/pyarrow && /work/venvs/pyarrow/bin/pip install pyarrow numpy
     /work/venvs/pyarrow/bin/python scripts/data/make_lerobot_v30_generic.py
"""
import json
import pathlib
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

DATASETS = pathlib.Path(__file__).resolve().parents[2] / "datasets"
STAR = DATASETS / "lerobot_v30_star"
ROOT = DATASETS / "lerobot_v30_generic"
VIEWS = {"observation.images.exterior": "observation.images.front",
         "observation.images.wrist": "observation.images.wrist"}
POSE_NAMES = ["x", "y", "z", "roll", "pitch", "yaw"]
DEFAULTS = ["timestamp", "frame_index", "episode_index", "index", "task_index"]


def stats(values):
    a = np.asarray(values, np.float64).reshape(len(values), -1)
    return {"min": a.min(0).tolist(), "max": a.max(0).tolist(), "mean": a.mean(0).tolist(),
            "std": a.std(0).tolist(), "count": [len(a)]}


def main():
    if ROOT.exists():
        shutil.rmtree(ROOT)
    (ROOT / "meta/episodes/chunk-000").mkdir(parents=True)
    (ROOT / "data/chunk-000").mkdir(parents=True)
    for old, new in VIEWS.items():
        dst = ROOT / f"videos/{new}/chunk-000"
        dst.mkdir(parents=True)
        shutil.copy(STAR / f"videos/{old}/chunk-000/file-000.mp4", dst / "file-000.mp4")
    shutil.copy(STAR / "meta/tasks.parquet", ROOT / "meta/tasks.parquet")

    star = pq.read_table(STAR / "data/chunk-000/file-000.parquet").to_pydict()
    episodes = sorted(set(star["episode_index"]))
    per_episode = []
    for ep in episodes:
        rows = [i for i, e in enumerate(star["episode_index"]) if e == ep]
        pose = [star["observation.ee_pose"][i] for i in rows]
        grip = [star["observation.gripper_position"][i] for i in rows]
        state = [p + [g] for p, g in zip(pose, grip)]
        action = [state[min(n + 1, len(rows) - 1)] for n in range(len(rows))]
        cols = {"observation.state": pa.array(state, pa.list_(pa.float32(), 7)),
                "action": pa.array(action, pa.list_(pa.float32(), 7))}
        for key in DEFAULTS:
            typ = pa.float32() if key == "timestamp" else pa.int64()
            cols[key] = pa.array([star[key][i] for i in rows], typ)
        per_episode.append(pa.table(cols))
    path = ROOT / "data/chunk-000/file-000.parquet"
    with pq.ParquetWriter(path, per_episode[0].schema) as w:
        for t in per_episode:
            w.write_table(t)

    # The episode table keeps STAR's locations (renamed video keys) and gets fresh stats.
    meta = pq.read_table(STAR / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    table = {}
    for key, values in meta.items():
        if key.startswith("stats/"):
            continue
        for old, new in VIEWS.items():
            key = key.replace(f"videos/{old}/", f"videos/{new}/")
        table[key] = values
    for name in ["observation.state", "action", "timestamp"]:
        per = [stats(t.column(name).to_pylist()) for t in per_episode]
        for stat in ["min", "max", "mean", "std", "count"]:
            table[f"stats/{name}/{stat}"] = [s[stat] for s in per]
    pq.write_table(pa.table(table), ROOT / "meta/episodes/chunk-000/file-000.parquet")

    everything = pa.concat_tables(per_episode)
    (ROOT / "meta/stats.json").write_text(json.dumps(
        {k: stats(everything.column(k).to_pylist()) for k in ["observation.state", "action"]},
        indent=4))

    info = json.loads((STAR / "meta/info.json").read_text())
    old_features = info["features"]
    info["robot_type"] = "franka"
    info["features"] = {
        **{new: old_features[old] for old, new in VIEWS.items()},
        "observation.state": {"dtype": "float32", "shape": [7],
                              "names": {"motors": POSE_NAMES + ["gripper"]}},
        "action": {"dtype": "float32", "shape": [7], "names": POSE_NAMES + ["gripper"]},
        **{k: old_features[k] for k in DEFAULTS},
    }
    (ROOT / "meta/info.json").write_text(json.dumps(info, indent=4))


if __name__ == "__main__":
    main()
