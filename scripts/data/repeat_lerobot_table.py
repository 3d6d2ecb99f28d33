#!/usr/bin/env python3
"""Makes a larger LeRobot v3.0 dataset for `stpi-data stats` alone (scripts/bench_stats.sh): the
tables of SRC repeated K times, copy k in its own data file `file-{k:03d}.parquet` with episode
and row indices shifted, and the sub-task sidecar repeated to match. The videos are a link to
SRC's and every copy's episodes point at SRC's video files: the statistics never open a video,
and a reader that did would see the frame counts it expects.

With --one-row-group each data file is written as one row group, as LeRobot's v2.1 -> v3.0
conversion and `aggregate` write them (its recorder writes a row group per episode): reading one
episode then decodes the whole file unless the reader shares reads between episodes.

Run: /work/venvs/lerobot/bin/python scripts/data/repeat_lerobot_table.py SRC OUT K [--one-row-group]
"""
import argparse
import json
import pathlib
import shutil

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq


def shifted(table, column, by):
    i = table.schema.get_field_index(column)
    return table.set_column(i, column, pc.add(table[column], pa.scalar(by, table[column].type)))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("src", type=pathlib.Path)
    parser.add_argument("out", type=pathlib.Path)
    parser.add_argument("k", type=int)
    parser.add_argument("--one-row-group", action="store_true")
    args = parser.parse_args()
    src, out = args.src, args.out
    if out.exists():
        shutil.rmtree(out)
    (out / "meta/episodes/chunk-000").mkdir(parents=True)
    (out / "data/chunk-000").mkdir(parents=True)
    (out / "videos").symlink_to(src.resolve() / "videos")
    shutil.copy(src / "meta/tasks.parquet", out / "meta/tasks.parquet")
    info = json.loads((src / "meta/info.json").read_text())
    data = pq.read_table(src / "data/chunk-000/file-000.parquet")
    episodes = pq.read_table(src / "meta/episodes/chunk-000/file-000.parquet")
    n_eps, n_rows = info["total_episodes"], info["total_frames"]
    copies = []
    for k in range(args.k):
        part = shifted(shifted(data, "episode_index", k * n_eps), "index", k * n_rows)
        name = out / f"data/chunk-000/file-{k:03d}.parquet"
        if args.one_row_group:
            pq.write_table(part, name, row_group_size=len(part))
        else:  # a row group per episode, as LeRobot's recorder writes them
            with pq.ParquetWriter(name, part.schema) as writer:
                for e in range(n_eps):
                    mask = pc.equal(part["episode_index"], k * n_eps + e)
                    writer.write_table(part.filter(mask))
        eps = shifted(episodes, "episode_index", k * n_eps)
        for column in ["dataset_from_index", "dataset_to_index"]:
            eps = shifted(eps, column, k * n_rows)
        eps = shifted(eps, "data/file_index", k)
        copies.append(eps)
    pq.write_table(pa.concat_tables(copies), out / "meta/episodes/chunk-000/file-000.parquet")
    info["total_episodes"], info["total_frames"] = n_eps * args.k, n_rows * args.k
    info["splits"] = {"train": f"0:{n_eps * args.k}"}
    (out / "meta/info.json").write_text(json.dumps(info, indent=4))
    lines = [json.loads(line) for line in (src / "meta/subtasks.jsonl").read_text().splitlines()]
    with open(out / "meta/subtasks.jsonl", "w") as f:
        for k in range(args.k):
            for line in lines:
                f.write(json.dumps({**line, "episode_index": line["episode_index"] + k * n_eps})
                        + "\n")


if __name__ == "__main__":
    main()
