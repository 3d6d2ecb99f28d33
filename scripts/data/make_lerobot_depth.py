#!/usr/bin/env python3
"""Writes the RGB-D LeRobot v3.0 fixture `datasets/lerobot_v30_depth/`: the layout STAR would
most likely have with depth, as LeRobot's current writer (HEAD, Python >= 3.12, so not
installable here) lays depth out:

- `observation.images.front`: colour video, AV1 (libsvtav1, yuv420p, g=2, crf 30: LeRobot's
  defaults);
- `observation.images.front_depth`: LeRobot's quantised depth video: depth in metres to 12-bit
  codes with `lerobot.datasets.depth_utils.quantize_depth`'s formula (log, depth_min 0.01 m,
  depth_max 10 m, shift 3.5 m, float32 as numpy runs it), HEVC `gray12le` lossless
  (`x265-params lossless=1`, g=2), the feature's `info` marked `is_depth_map` with the
  `video.depth_*` keys;
- `observation.images.wrist` / `observation.images.wrist_depth`: `image` features, an 8-bit
  PNG and a 16-bit millimetre PNG (`info.depth_unit: "mm"`) in the parquet's `{bytes, path}`
  struct.

Two episodes in one data file and one video file per camera (episode 1 starts 0.6 s in), 6 and
4 frames at 10 fps, 64x64. Depth, for frame f of episode e at column x, row y:
  front: 0.5 + 0.25 f + 0.5 e + 0.01 x metres, 0 (no reading) at x = y = 0;
  wrist: 300 + 10 f + 100 e + y millimetres, 0 at x = y = 0.
The tests check every pixel against these formulas, so a frame decoded from the wrong time is
off by 0.25 m (10 mm) and fails.

Run: /work/venvs/depthfix/bin/python scripts/data/make_lerobot_depth.py
     (venv: pip install pyarrow==22.0.0 numpy pillow; needs Debian's ffmpeg 5.1 on the PATH)
"""
import io
import json
import math
import pathlib
import shutil
import subprocess

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

import motion

ROOT = pathlib.Path(__file__).resolve().parents[2] / "datasets" / "lerobot_v30_depth"
FPS = 10
SIDE = 64  # SVT-AV1 rejects frames under 64 px
EPISODES = [("stack the cup on the plate fast", 6), ("stack the cup on the plate slowly", 4)]
DEPTH = {"depth_min": 0.01, "depth_max": 10.0, "shift": 3.5, "use_log": True}
FRONT, FRONT_DEPTH = "observation.images.front", "observation.images.front_depth"
WRIST, WRIST_DEPTH = "observation.images.wrist", "observation.images.wrist_depth"


def front_depth_m(e, f):
    d = np.tile(0.5 + 0.25 * f + 0.5 * e + 0.01 * np.arange(SIDE, dtype=np.float32), (SIDE, 1))
    d[0, 0] = 0.0
    return d.astype(np.float32)


def wrist_depth_mm(e, f):
    d = np.tile((300 + 10 * f + 100 * e + np.arange(SIDE))[:, None], (1, SIDE)).astype(np.uint16)
    d[0, 0] = 0
    return d


def quantize(depth_m):
    """lerobot.datasets.depth_utils.quantize_depth, metres in, log mode, float32."""
    lo = math.log(DEPTH["depth_min"] + DEPTH["shift"])
    hi = math.log(DEPTH["depth_max"] + DEPTH["shift"])
    norm = (np.log(depth_m + np.float32(DEPTH["shift"])) - lo) / (hi - lo)
    return np.rint(norm * 4095).clip(0, 4095).astype(np.uint16)


def colour(e, f):
    img = np.full((SIDE, SIDE, 3), (40, 90 + 60 * e, 140), np.uint8)
    x = 4 + 8 * f
    img[20:44, x:x + 8] = (250, 200, 20)
    return img


def png(array):
    out = io.BytesIO()
    Image.fromarray(array).save(out, format="PNG")
    return out.getvalue()


def encode(frames, pix_in, path, codec_args):
    path.parent.mkdir(parents=True, exist_ok=True)
    raw = b"".join(np.ascontiguousarray(f).tobytes() for f in frames)
    subprocess.run(["ffmpeg", "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", pix_in,
                    "-s", f"{SIDE}x{SIDE}", "-r", str(FPS), "-i", "pipe:0", *codec_args,
                    str(path)], input=raw, check=True)


def main():
    if ROOT.exists():
        shutil.rmtree(ROOT)
    rows = {k: [] for k in ["observation.ee_pose", "observation.gripper_position", WRIST,
                            WRIST_DEPTH, "timestamp", "frame_index", "episode_index", "index",
                            "task_index"]}
    front, codes, episodes, start = [], [], [], 0
    for e, (task, n) in enumerate(EPISODES):
        for f in range(n):
            rows["observation.ee_pose"].append(motion.pose(e, f))
            rows["observation.gripper_position"].append(motion.gripper(f, n))
            rows[WRIST].append({"bytes": png(colour(e, f)[::-1].copy()), "path": None})
            rows[WRIST_DEPTH].append({"bytes": png(wrist_depth_mm(e, f)), "path": None})
            rows["timestamp"].append(f / FPS)
            rows["frame_index"].append(f)
            rows["episode_index"].append(e)
            rows["index"].append(start + f)
            rows["task_index"].append(e)
            front.append(colour(e, f))
            codes.append(quantize(front_depth_m(e, f)))
        episodes.append({"episode_index": e, "tasks": [task], "length": n,
                         "data/chunk_index": 0, "data/file_index": 0,
                         "dataset_from_index": start, "dataset_to_index": start + n,
                         **{f"videos/{k}/{c}": v for k in (FRONT, FRONT_DEPTH)
                            for c, v in [("chunk_index", 0), ("file_index", 0),
                                         ("from_timestamp", start / FPS),
                                         ("to_timestamp", (start + n) / FPS)]},
                         "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        start += n

    image = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    data = pa.table({
        "observation.ee_pose": pa.array(rows["observation.ee_pose"], pa.list_(pa.float32(), 6)),
        "observation.gripper_position": pa.array(rows["observation.gripper_position"],
                                                 pa.float32()),
        WRIST: pa.array(rows[WRIST], image),
        WRIST_DEPTH: pa.array(rows[WRIST_DEPTH], image),
        "timestamp": pa.array(rows["timestamp"], pa.float32()),
        **{k: pa.array(rows[k], pa.int64())
           for k in ["frame_index", "episode_index", "index", "task_index"]},
    })
    (ROOT / "data/chunk-000").mkdir(parents=True)
    pq.write_table(data, ROOT / "data/chunk-000/file-000.parquet")
    (ROOT / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(episodes),
                   ROOT / "meta/episodes/chunk-000/file-000.parquet")
    pq.write_table(pa.table({"task": [t for t, _ in EPISODES],
                             "task_index": pa.array(range(len(EPISODES)), pa.int64())}),
                   ROOT / "meta/tasks.parquet")

    video = ROOT / "videos/{}/chunk-000/file-000.mp4"
    encode(front, "rgb24", pathlib.Path(str(video).format(FRONT)),
           ["-c:v", "libsvtav1", "-pix_fmt", "yuv420p", "-g", "2", "-crf", "30"])
    encode(codes, "gray12le", pathlib.Path(str(video).format(FRONT_DEPTH)),
           ["-c:v", "libx265", "-pix_fmt", "gray12le", "-g", "2",
            "-x265-params", "lossless=1:log-level=error"])

    def visual(channels, info):
        return {"dtype": "video" if info.get("video.codec") else "image",
                "shape": [SIDE, SIDE, channels], "names": ["height", "width", "channels"],
                **({"info": info} if info else {})}

    colour_info = {"video.height": SIDE, "video.width": SIDE, "video.codec": "av1",
                   "video.pix_fmt": "yuv420p", "video.fps": FPS, "video.channels": 3,
                   "has_audio": False}
    depth_info = {"video.height": SIDE, "video.width": SIDE, "video.codec": "hevc",
                  "video.pix_fmt": "gray12le", "video.fps": FPS, "video.channels": 1,
                  "has_audio": False, "is_depth_map": True, "depth_unit": "mm",
                  **{f"video.{k}": v for k, v in DEPTH.items()}}
    scalar = lambda dtype, n: {"dtype": dtype, "shape": [n], "names": None}
    info = {
        "codebase_version": "v3.0", "robot_type": "franka_fr3",
        "total_episodes": len(EPISODES), "total_frames": start, "total_tasks": len(EPISODES),
        "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
        "fps": FPS, "splits": {"train": f"0:{len(EPISODES)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": {
            FRONT: visual(3, colour_info),
            FRONT_DEPTH: visual(1, depth_info),
            WRIST: visual(3, {}),
            WRIST_DEPTH: visual(1, {"is_depth_map": True, "depth_unit": "mm"}),
            "observation.ee_pose": {**scalar("float32", 6),
                                    "names": ["x", "y", "z", "roll", "pitch", "yaw"]},
            "observation.gripper_position": scalar("float32", 1),
            "timestamp": scalar("float32", 1),
            **{k: scalar("int64", 1)
               for k in ["frame_index", "episode_index", "index", "task_index"]},
        },
    }
    (ROOT / "meta/info.json").write_text(json.dumps(info, indent=4))
    pose = np.asarray(rows["observation.ee_pose"], np.float64)
    (ROOT / "meta/stats.json").write_text(json.dumps({"observation.ee_pose": {
        "min": pose.min(0).tolist(), "max": pose.max(0).tolist(), "mean": pose.mean(0).tolist(),
        "std": pose.std(0).tolist(), "count": [len(pose)]}}, indent=4))
    with open(ROOT / "meta/subtasks.jsonl", "w") as out:
        for e, (_, n) in enumerate(EPISODES):
            half = n // 2
            out.write(json.dumps({"episode_index": e, "subtasks": [
                {"start_frame": 0, "end_frame": half, "description": "grasp the cup",
                 "target": {"center": [0.42, 0.0, 0.05], "size": [0.06, 0.06, 0.09]}},
                {"start_frame": half, "end_frame": n, "description": "put it on the plate",
                 "target": {"center": [0.5, 0.1, 0.02], "size": None}}]}) + "\n")
    for p in sorted(ROOT.glob("**/*")):
        if p.is_file():
            print(p.stat().st_size, p.relative_to(ROOT.parent))


if __name__ == "__main__":
    main()
