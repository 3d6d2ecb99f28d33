#!/usr/bin/env python3
"""Writes the loader benchmark's dataset (issue 21): a LeRobot v3.0 dataset of realistic size made
by the real writer, `lerobot==0.4.4` (LeRobotDataset.create / add_frame / save_episode /
finalize: parquet tables, AV1 video through PyAV's libsvtav1 at LeRobot's defaults g=2, crf=30).

20 episodes x 300 frames at 15 fps, DROID's features as LeRobot's DROID port names them (the
keys stpi guesses without a config, `crates/stpi-data/src/lerobot/roles.rs`):

  observation.images.exterior_1_left, observation.images.wrist_left   224x224 AV1 video
  observation.state.cartesian_position [6]  observation.state.joint_position [7]
  observation.state.gripper_position [1]    action.gripper_position [1]
  action.joint_position [7]                 action [8] (joints + gripper, as DROID's)
  a task per episode, and a 3-sub-task sidecar meta/subtasks.jsonl (SPEC 5.1)

The pictures are not flat colour, so the encoder and decoders work as on camera video: each
episode's scene is a multi-octave noise texture that the exterior camera pans over slowly and the
wrist camera sweeps over fast (zooming), with a textured "gripper" blob following the end
effector, a second object, and per-frame sensor noise.

Also writes `<out>/stpi.toml`, a data config for stpi (`stpi-data stats`, `stpi-bench loader`)
whose source is the folder it lies in, so it stays valid wherever the dataset is moved; then
touches `<out>/READY`.

Run: /work/venvs/lerobot/bin/python scripts/data/make_lerobot_bench.py [OUT]
     (default OUT /work/bench/lerobot_bench; it is replaced)
"""
import json
import math
import pathlib
import shutil
import sys
import time

import numpy as np
from PIL import Image
from lerobot.datasets.lerobot_dataset import LeRobotDataset

EPISODES = 20
FRAMES = 300
FPS = 15
SIDE = 224
TEXTURE = 640
VIEWS = ["observation.images.exterior_1_left", "observation.images.wrist_left"]
TASKS = ["put the marker in the cup", "wipe the table", "open the drawer", "stack the blocks",
         "pick up the red block and place it in the bowl"]
PHASES = ["reach the {}", "grasp the {}", "move it to the target"]
OBJECTS = ["marker", "cloth", "handle", "block", "red block"]

STPI_CONFIG = """\
# Written by scripts/data/make_lerobot_bench.py: the loader benchmark's dataset as stpi reads it
# (`stpi-bench loader --data <this file>`, `stpi-data stats <this file>`). Paths are relative to
# this file, so the source is the dataset folder it lies in. [model] gives the sample shape: the
# paper preset's W = 4 frames, V = 2 views, H = 16 steps, 224-pixel images.

seed = 0

[model]
preset = "paper"

[data]
batch_size = 8
stride = 1
workers = 2
prefetch = 4

[[data.sources]]
kind = "lerobot"
path = "."
[data.sources.features]
views = ["observation.images.exterior_1_left", "observation.images.wrist_left"]
"""


def video():
    return {"dtype": "video", "shape": (SIDE, SIDE, 3), "names": ["height", "width", "channels"]}


def floats(n, names=None):
    return {"dtype": "float32", "shape": (n,), "names": names}


FEATURES = {
    **{v: video() for v in VIEWS},
    "observation.state.cartesian_position": floats(6, {"axes": ["x", "y", "z", "roll", "pitch", "yaw"]}),
    "observation.state.joint_position": floats(7, [f"joint_{j}" for j in range(7)]),
    "observation.state.gripper_position": floats(1),
    "action.gripper_position": floats(1),
    "action.joint_position": floats(7, [f"joint_{j}" for j in range(7)]),
    "action": floats(8, [f"joint_{j}" for j in range(7)] + ["gripper"]),
}


def texture(rng):
    """A TEXTURE^2 RGB scene: octaves of smoothly upsampled noise, coloured per channel."""
    acc = np.zeros((TEXTURE, TEXTURE, 3), np.float32)
    for octave, cells in enumerate([5, 10, 20, 40, 80, 160]):
        grid = rng.random((cells, cells, 3)).astype(np.float32) * 255
        up = Image.fromarray(grid.astype(np.uint8)).resize((TEXTURE, TEXTURE), Image.BICUBIC)
        acc += np.asarray(up, np.float32) * 0.75 ** octave
    acc = (acc - acc.min()) / (acc.max() - acc.min())
    tint = rng.random(3) * 0.6 + 0.4
    scene = acc * tint * 255
    # Clutter with hard edges, as a table top has: the codec's hardest content.
    for _ in range(40):
        w, h = rng.integers(12, 90, 2)
        x, y = rng.integers(0, TEXTURE - 90, 2)
        scene[y:y + h, x:x + w] = scene[y:y + h, x:x + w] * 0.3 + rng.random(3) * 180
    return scene.astype(np.uint8)


def blob(rng, size):
    """A textured object with a soft round mask: `size`^2 RGB and its alpha."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    r = np.hypot(xx - size / 2, yy - size / 2) / (size / 2)
    alpha = np.clip((1.0 - r) * 4, 0, 1)[..., None]
    stripes = 0.5 + 0.5 * np.sin(xx[..., None] * 0.6 + yy[..., None] * 0.3 + rng.random(3) * 6)
    colour = rng.random(3) * 200 + 55
    return (stripes * colour).astype(np.float32), alpha


def paste(img, obj, alpha, cx, cy):
    size = obj.shape[0]
    x0, y0 = int(cx) - size // 2, int(cy) - size // 2
    xs, ys = slice(max(x0, 0), min(x0 + size, SIDE)), slice(max(y0, 0), min(y0 + size, SIDE))
    if xs.start >= xs.stop or ys.start >= ys.stop:
        return
    o = obj[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0]
    a = alpha[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0]
    img[ys, xs] = img[ys, xs] * (1 - a) + o * a


def motion(e, i):
    """Pose [x, y, z, roll, pitch, yaw], 7 joints and the gripper of frame i of episode e:
    smooth, bounded, different per episode."""
    u = 2 * math.pi * i / FRAMES
    pose = [0.45 + 0.12 * math.sin(u + 0.3 * e), 0.15 * math.sin(2 * u + e),
            0.25 + 0.08 * math.cos(u + 0.5 * e), math.pi, 0.1 * math.sin(3 * u), 0.6 * math.sin(u + e)]
    joints = [0.3 * j - 0.9 + 0.4 * math.sin(u * (1 + j % 3) + e + j) for j in range(7)]
    grip = math.sin(math.pi * i / FRAMES * 3) ** 2
    return pose, joints, grip


def camera(scene, objects, noise_rng, view, pose, grip, i):
    """The SIDE^2 frame of one view: a crop of the scene, the objects, sensor noise."""
    x, y, _, _, _, yaw = pose
    if view == 0:  # exterior: slow pan
        span = TEXTURE - SIDE
        ox = int(span / 2 + span / 3 * math.sin(2 * math.pi * i / FRAMES))
        oy = int(span / 2 + span / 4 * math.cos(2 * math.pi * i / FRAMES))
        img = scene[oy:oy + SIDE, ox:ox + SIDE].astype(np.float32)
    else:  # wrist: follows the end effector, zooms as the gripper closes
        crop = int(SIDE * (1.4 - 0.5 * grip))
        # Cut 1.5x wider than shown, so the rotation leaves no empty corners in the middle.
        wide = int(crop * 1.5)
        cx = int((TEXTURE - wide) * (0.5 + 0.8 * (x - 0.45)))
        cy = int((TEXTURE - wide) * (0.5 + 1.2 * y))
        patch = Image.fromarray(scene[cy:cy + wide, cx:cx + wide]).rotate(math.degrees(yaw))
        m = (wide - crop) // 2
        patch = patch.crop((m, m, m + crop, m + crop))
        img = np.asarray(patch.resize((SIDE, SIDE), Image.BILINEAR), np.float32)
    (arm, arm_alpha), (thing, thing_alpha) = objects
    paste(img, thing, thing_alpha, SIDE * 0.6, SIDE * 0.55)
    if view == 0:
        paste(img, arm, arm_alpha, SIDE * (0.5 + 2.2 * (x - 0.45)), SIDE * (0.5 + 1.6 * y))
    img += noise_rng.normal(0, 3, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def subtasks(e, task):
    obj = OBJECTS[e % len(OBJECTS)]
    cuts = [0, 100 + 3 * e, 200 - 2 * e, FRAMES]
    out = []
    for k in range(3):
        pose, _, _ = motion(e, cuts[k + 1] - 1)
        out.append({"start_frame": cuts[k], "end_frame": cuts[k + 1],
                    "description": PHASES[k].format(obj) if k < 2 else PHASES[k],
                    "target": {"center": [round(v, 4) for v in pose[:3]],
                               "size": [0.05, 0.05, 0.05] if k != 1 else None}})
    return {"episode_index": e, "subtasks": out}


def main():
    out = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "/work/bench/lerobot_bench")
    if out.exists():
        shutil.rmtree(out)
    start = time.time()
    ds = LeRobotDataset.create(repo_id="stpi/lerobot_bench", fps=FPS, features=FEATURES,
                               root=out, robot_type="franka", use_videos=True,
                               image_writer_threads=2)
    rng = np.random.default_rng(0)
    sidecar = []
    for e in range(EPISODES):
        task = f"{TASKS[e % len(TASKS)]} ({e})"
        scenes = [texture(rng), texture(rng)]
        objects = (blob(rng, 56), blob(rng, 40))
        for i in range(FRAMES):
            pose, joints, grip = motion(e, i)
            _, next_joints, next_grip = motion(e, min(i + 1, FRAMES - 1))
            frame = {v: camera(scenes[k], objects, rng, k, pose, grip, i) for k, v in enumerate(VIEWS)}
            ds.add_frame({
                **frame,
                "observation.state.cartesian_position": np.array(pose, np.float32),
                "observation.state.joint_position": np.array(joints, np.float32),
                "observation.state.gripper_position": np.array([grip], np.float32),
                # The command leads the measurement by a frame.
                "action.gripper_position": np.array([next_grip], np.float32),
                "action.joint_position": np.array(next_joints, np.float32),
                "action": np.array(next_joints + [next_grip], np.float32),
                "task": task,
            })
        ds.save_episode()
        sidecar.append(subtasks(e, task))
        print(f"episode {e + 1}/{EPISODES} written, {time.time() - start:.0f} s", flush=True)
    ds.finalize()
    with open(out / "meta" / "subtasks.jsonl", "w") as f:
        for line in sidecar:
            f.write(json.dumps(line) + "\n")
    (out / "stpi.toml").write_text(STPI_CONFIG)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    (out / "READY").touch()
    print(json.dumps({"root": str(out), "episodes": EPISODES, "frames": EPISODES * FRAMES,
                      "bytes": size, "seconds": round(time.time() - start, 1)}))


if __name__ == "__main__":
    main()
