#!/usr/bin/env python3
"""Samples per second of LeRobot's loader, the side `stpi-bench loader` is compared with
(issue 21, point 1): `lerobot.datasets.lerobot_dataset.LeRobotDataset` on the dataset of
`scripts/data/make_lerobot_bench.py`, under a torch `DataLoader`, printed as one JSON line.

The window is what stpi's loader builds for a sample: both views at the W frame offsets
-(W-1)*stride ... 0 (`delta_timestamps`, in seconds at the dataset's fps), and the action chunk
of H steps from the current frame, as a pi0.5 training config asks for it. Indices are drawn at
random (`shuffle=True`), batches of `--batch`, `num_workers = --workers`, LeRobot's default video
backend (torchcodec where it is installed) or `--backend pyav`.

`--threads` sets torch's intra-op threads in the main process and in every worker (a DataLoader
worker would otherwise run with one), so both sides get the same thread count.

Run: /work/venvs/lerobot/bin/python scripts/bench_loader_lerobot.py \
       --root /work/bench/lerobot_bench --workers 2 [--backend pyav]
"""
import argparse
import functools
import importlib.metadata
import json
import os
import resource
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402


def parse():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--root", default="/work/bench/lerobot_bench")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--backend", default=None, help="torchcodec, pyav (default: LeRobot's own choice)")
    p.add_argument("--window", type=int, default=4)
    p.add_argument("--stride", type=int, default=1)
    p.add_argument("--horizon", type=int, default=16)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--warmup", type=int, default=4)
    p.add_argument("--batches", type=int, default=40)
    p.add_argument("--threads", type=int, default=os.cpu_count())
    return p.parse_args()


def set_threads(threads, _worker):
    torch.set_num_threads(threads)


def delta_timestamps(meta, args):
    fps = meta.fps
    window = [-(args.window - 1 - i) * args.stride / fps for i in range(args.window)]
    dt = {key: window for key in meta.video_keys}
    dt["action"] = [k / fps for k in range(args.horizon)]
    return dt


def main():
    args = parse()
    torch.set_num_threads(args.threads)
    probe = LeRobotDataset("stpi/lerobot_bench", root=args.root)
    ds = LeRobotDataset("stpi/lerobot_bench", root=args.root,
                        delta_timestamps=delta_timestamps(probe.meta, args),
                        video_backend=args.backend)
    threads = args.threads
    loader = torch.utils.data.DataLoader(
        ds, batch_size=args.batch, shuffle=True, num_workers=args.workers,
        generator=torch.Generator().manual_seed(0),
        worker_init_fn=functools.partial(set_threads, threads),
        persistent_workers=args.workers > 0)
    batches = iter(loader)
    for _ in range(args.warmup):
        next(batches)
    start = time.perf_counter()
    samples = 0
    for _ in range(args.batches):
        batch = next(batches)
        samples += len(batch["action"])
    seconds = time.perf_counter() - start
    view = batch[ds.meta.video_keys[0]]
    rate = samples / seconds
    print(json.dumps({
        "impl": "lerobot",
        "lerobot_version": importlib.metadata.version("lerobot"),
        "backend": ds.video_backend,
        "workers": args.workers,
        "threads": threads,
        "batch": args.batch,
        "window": args.window,
        "horizon": args.horizon,
        "views": len(ds.meta.video_keys),
        "image_shape": list(view.shape[1:]),
        "dataset_samples": len(ds),
        "samples": samples,
        "seconds": round(seconds, 3),
        "samples_per_s": round(rate, 2),
        "worker_ms_per_sample": round(1e3 * max(args.workers, 1) / rate, 2),
        "main_peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "loadavg_1m": os.getloadavg()[0],
    }))


if __name__ == "__main__":
    main()
