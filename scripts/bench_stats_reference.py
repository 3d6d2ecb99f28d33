#!/usr/bin/env python3
"""The two norm-statistics computations a user would otherwise run, timed on a LeRobot v3.0
dataset; prints one JSON line (frames, seconds, frames_per_s). `scripts/bench_stats.sh` runs both
next to `stpi-data stats` on the same threads.

  openpi   openpi's `scripts/compute_norm_stats.py` loop: `LeRobotDataset` with the action chunk
           as `delta_timestamps` (pi05_droid's action_horizon 15), the DROID repack and input
           transform, a torch `DataLoader` as openpi's `TorchDataLoader` builds it (batch 32, the
           train config's batch size; `--threads` spawned workers, persistent, drop_last) and
           openpi's own `RunningStats` (imported from openpi's sources) over `state` and
           `actions`. What differs from running openpi's script is listed in docs/performance.md
           ("Norm stats").
  lerobot  LeRobot's quantile statistics for π0.5 (`augment_dataset_quantile_stats.py` of
           lerobot 0.4.4): `compute_quantile_stats_for_dataset` over the dataset, then
           `write_stats`; the script's final `push_to_hub` is left out. Run it on a copy: it
           rewrites `meta/stats.json`.

Run: /work/venvs/openpi-norm/bin/python scripts/bench_stats_reference.py openpi|lerobot \
         --root DATASET [--threads N] [--frames N]
     (venv: lerobot==0.4.4 and torch, openpi's `src` on the path, numpydantic; see
      docs/performance.md)
"""
import argparse
import json
import time

import numpy as np
import torch

# pi05_droid's Pi0Config(action_horizon=15) and TrainConfig's batch_size default.
ACTION_HORIZON = 15
BATCH = 32


class DroidInputs:
    """The repack of a LeRobot DROID port to openpi's keys followed by what openpi's
    `DroidInputs` does with them (state = joints ++ gripper; images to uint8 HWC), then openpi's
    `RemoveStrings`. Written here because openpi's transforms import its JAX model code."""

    def __init__(self, views, joints, gripper, actions):
        self.views, self.joints, self.gripper, self.actions = views, joints, gripper, actions

    def __call__(self, item):
        # LeRobot hands a one-value feature back as a scalar.
        out = {"state": np.concatenate([np.atleast_1d(item[self.joints]),
                                        np.atleast_1d(item[self.gripper])]),
               "actions": np.asarray(item[self.actions])}
        for n, key in enumerate(self.views):
            image = np.asarray(item[key])
            if np.issubdtype(image.dtype, np.floating):
                image = (255 * image).astype(np.uint8)
            if image.shape[0] == 3:
                image = np.transpose(image, (1, 2, 0))
            out[f"image_{n}"] = image
        return out


class Transformed(torch.utils.data.Dataset):
    def __init__(self, dataset, transform):
        self.dataset, self.transform = dataset, transform

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, i):
        return self.transform(self.dataset[i])


def collate(items):
    return {k: np.stack([item[k] for item in items]) for k in items[0]}


def run_openpi(args):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from openpi.shared.normalize import RunningStats

    meta = LeRobotDatasetMetadata(args.repo_id, root=args.root)
    chunk = [t / meta.fps for t in range(ACTION_HORIZON)]
    dataset = LeRobotDataset(args.repo_id, root=args.root,
                             delta_timestamps={args.actions: chunk})
    dataset = Transformed(dataset, DroidInputs(meta.video_keys, args.joints, args.gripper,
                                               args.actions))
    # The first frames in order: the rate of a full pass (openpi's --max-frames would shuffle).
    frames = min(args.frames or len(dataset), len(dataset))
    dataset = torch.utils.data.Subset(dataset, range(frames))
    num_batches = frames // BATCH
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=BATCH, shuffle=False, num_workers=args.threads,
        multiprocessing_context="spawn", persistent_workers=True, collate_fn=collate,
        drop_last=True, generator=torch.Generator().manual_seed(0))
    stats = {key: RunningStats() for key in ["state", "actions"]}
    for n, batch in enumerate(loader):
        if n >= num_batches:
            break
        for key, s in stats.items():
            s.update(np.asarray(batch[key]))
    for s in stats.values():
        s.get_statistics()
    return num_batches * BATCH


def run_lerobot(args):
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.utils import write_stats
    from lerobot.datasets.v30 import augment_dataset_quantile_stats as augment

    dataset = LeRobotDataset(repo_id=args.repo_id, root=args.root)
    if not args.frames or args.frames >= dataset.num_frames:
        stats = augment.compute_quantile_stats_for_dataset(dataset)
        frames = dataset.num_frames
    else:
        # The script's own loop (sequential: the dataset has videos) over the episodes that
        # start within the first `frames` frames.
        episodes = [e for e in range(dataset.num_episodes)
                    if dataset.meta.episodes[e]["dataset_from_index"] < args.frames]
        stats = aggregate_stats([augment.process_single_episode(dataset, e) for e in episodes])
        frames = dataset.meta.episodes[episodes[-1]]["dataset_to_index"]
    write_stats(stats, dataset.meta.root)
    return frames


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("tool", choices=["openpi", "lerobot"])
    parser.add_argument("--root", required=True)
    parser.add_argument("--repo-id", default="stpi/bench")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--frames", type=int, default=0,
                        help="only the first FRAMES frames (openpi) or the episodes starting "
                             "within them (lerobot); 0: all")
    parser.add_argument("--actions", default="action")
    parser.add_argument("--joints", default="observation.state.joint_position")
    parser.add_argument("--gripper", default="observation.state.gripper_position")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    frames = (run_openpi if args.tool == "openpi" else run_lerobot)(args)
    seconds = time.perf_counter() - start
    print(json.dumps({"tool": args.tool, "threads": args.threads, "frames": frames,
                      "seconds": round(seconds, 3), "frames_per_s": round(frames / seconds, 1)}))


if __name__ == "__main__":
    main()
