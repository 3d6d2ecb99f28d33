#!/usr/bin/env python3
"""Writes the DROID RLDS fixture: a droid/1.0.1-layout TFRecord shard with two episodes, the
`features.json` and `dataset_info.json` TFDS writes beside it, its DROID-ST sub-task sidecar keyed
by `file_path`, and a bad-CRC copy of one record.

The two JSON files follow TFDS's proto3 JSON as DROID publishes it (docs/the-droid-dataset.md
shows its features.json): nested `featuresDict`s, `steps` as a `sequence`, int64s as strings. They
list what the shard holds, images at the fixture's 36x64 (DROID: 180x320), and one shard of 2
episodes.

The protobuf (tf.train.Example) and the TFRecord framing are written by hand with the standard
library, following tensorflow/core/example/{example,feature}.proto and TFDS's example serializer
(steps flattened: T values per step feature concatenated; floats as float_list, bools and ints as
int64_list, text as bytes_list). No TensorFlow. JPEGs come from Pillow.

Run: /work/venvs/lerobot/bin/python scripts/data/make_droid_rlds.py   (needs numpy, pillow)
"""
import io
import json
import pathlib
import struct

import numpy as np
from PIL import Image

import motion

ROOT = pathlib.Path(__file__).resolve().parents[2] / "datasets"
OUT = ROOT / "droid_rlds" / "droid" / "1.0.1"
BAD = ROOT / "bad" / "droid_rlds_bad_crc"
SHARD = "droid-train.tfrecord-00000-of-00001"
H, W = 36, 64  # DROID is 180x320; a fifth of it keeps the fixture small.


# ---- protobuf wire format -------------------------------------------------------------
def varint(n):
    n &= (1 << 64) - 1  # int64 negatives are ten-byte two's complement
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def field_bytes(tag, payload):
    return varint(tag << 3 | 2) + varint(len(payload)) + payload


def feature_bytes_list(values):
    return field_bytes(1, b"".join(field_bytes(1, v) for v in values))


def feature_float_list(values):
    packed = struct.pack("<%df" % len(values), *values)
    return field_bytes(2, field_bytes(1, packed))


def feature_int64_list(values):
    packed = b"".join(varint(int(v)) for v in values)
    return field_bytes(3, field_bytes(1, packed))


def example(features):
    entries = b"".join(
        field_bytes(1, field_bytes(1, k.encode()) + field_bytes(2, v))
        for k, v in sorted(features.items())
    )
    return field_bytes(1, entries)


# ---- TFRecord framing ---------------------------------------------------------------
def crc32c(data):
    crc = 0xFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def masked(data):
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def record(data):
    n = struct.pack("<Q", len(data))
    return n + struct.pack("<I", masked(n)) + data + struct.pack("<I", masked(data))


# ---- TFDS metadata -------------------------------------------------------------------
def tensor(dtype, *shape, cls="tensor_feature.Tensor"):
    return {"pythonClassName": "tensorflow_datasets.core.features." + cls,
            "tensor": {"shape": {"dimensions": [str(d) for d in shape]} if shape else {},
                       "dtype": dtype, "encoding": "none"}}


def scalar(dtype):
    return tensor(dtype, cls="scalar.Scalar")


def text():
    return {"pythonClassName": "tensorflow_datasets.core.features.text_feature.Text", "text": {}}


def image():
    return {"pythonClassName": "tensorflow_datasets.core.features.image_feature.Image",
            "image": {"shape": {"dimensions": [str(H), str(W), "3"]}, "dtype": "uint8",
                      "encodingFormat": "jpeg"}}


def features_dict(features):
    return {"pythonClassName": "tensorflow_datasets.core.features.features_dict.FeaturesDict",
            "featuresDict": {"features": features}}


def features_json():
    observation = features_dict({
        "exterior_image_1_left": image(), "exterior_image_2_left": image(),
        "wrist_image_left": image(), "cartesian_position": tensor("float64", 6),
        "gripper_position": tensor("float64", 1), "joint_position": tensor("float64", 7)})
    action_dict = features_dict({
        "cartesian_position": tensor("float64", 6), "gripper_position": tensor("float64", 1),
        "joint_position": tensor("float64", 7)})
    step = features_dict({
        "is_first": scalar("bool"), "is_last": scalar("bool"), "is_terminal": scalar("bool"),
        "language_instruction": text(), "language_instruction_2": text(),
        "language_instruction_3": text(), "observation": observation,
        "action_dict": action_dict, "action": tensor("float64", 7),
        "discount": scalar("float32"), "reward": scalar("float32")})
    return features_dict({
        "steps": {"pythonClassName": "tensorflow_datasets.core.features.dataset_feature.Dataset",
                  "sequence": {"feature": step, "length": "-1"}},
        "episode_metadata": features_dict({"file_path": text(), "recording_folderpath": text()})})


def dataset_info_json(shard_bytes, episodes):
    return {"fileFormat": "tfrecord", "moduleName": "droid.droid", "name": "droid",
            "version": "1.0.1",
            "splits": [{"filepathTemplate": "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}",
                        "name": "train", "numBytes": str(shard_bytes),
                        "shardLengths": [str(episodes)]}]}


# ---- episodes ------------------------------------------------------------------------
def jpeg(step, view):
    img = np.full((H, W, 3), (40 + 60 * view, 90, 160), np.uint8)
    x = 4 + 6 * step
    img[10:26, x : x + 12] = (230, 200, 40)
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=75)
    return buf.getvalue()


def episode(e, file_path, instruction, steps, x0, yaw0):
    # Hand-checkable motion (motion.py): yaw rate 0.05 rad per step, roll pi (gripper down).
    cart = [v for i in range(steps) for v in motion.pose(e, i, x0=x0, y0=0.1, yaw0=yaw0, rate=0.05)]
    grip = [motion.gripper(i, steps) for i in range(steps)]
    joints = [v for i in range(steps) for v in motion.joints(i)]
    views = ["exterior_image_1_left", "exterior_image_2_left", "wrist_image_left"]
    f = {
        "episode_metadata/file_path": feature_bytes_list([file_path.encode()]),
        "episode_metadata/recording_folderpath": feature_bytes_list(
            [file_path.rsplit("/", 1)[0].encode() + b"/recordings/MP4"]
        ),
        "steps/is_first": feature_int64_list([i == 0 for i in range(steps)]),
        "steps/is_last": feature_int64_list([i == steps - 1 for i in range(steps)]),
        "steps/is_terminal": feature_int64_list([i == steps - 1 for i in range(steps)]),
        "steps/language_instruction": feature_bytes_list([instruction.encode()] * steps),
        "steps/language_instruction_2": feature_bytes_list([b""] * steps),
        "steps/language_instruction_3": feature_bytes_list([b""] * steps),
        "steps/observation/cartesian_position": feature_float_list(cart),
        "steps/observation/gripper_position": feature_float_list(grip),
        "steps/observation/joint_position": feature_float_list(joints),
        "steps/action_dict/cartesian_position": feature_float_list(cart),
        "steps/action_dict/gripper_position": feature_float_list(grip),
        "steps/action_dict/joint_position": feature_float_list(joints),
        "steps/action": feature_float_list([0.0] * 7 * steps),
        "steps/discount": feature_float_list([1.0] * steps),
        "steps/reward": feature_float_list([float(i == steps - 1) for i in range(steps)]),
    }
    for v, name in enumerate(views):
        f["steps/observation/" + name] = feature_bytes_list([jpeg(i, v) for i in range(steps)])
    return example(f)


EPISODES = [
    ("/droid_raw/1.0.1/IRIS/success/2023-03-02/Thu_Mar__2_15:14:31_2023/trajectory.h5",
     "put the marker in the cup", 8, 0.40, 0.0),
    ("/droid_raw/1.0.1/ILIAD/failure/2023-04-11/Tue_Apr_11_10:02:17_2023/trajectory.h5",
     "", 5, 0.50, 0.5),
]

SUBTASKS = [
    {"file_path": EPISODES[0][0], "subtasks": [
        {"start_frame": 0, "end_frame": 4, "description": "reach the marker",
         "target": {"center": [0.46, 0.1, 0.25], "size": [0.02, 0.12, 0.02]}},
        {"start_frame": 4, "end_frame": 8, "description": "drop the marker into the cup",
         "target": {"center": [0.55, 0.2, 0.2], "size": None}, "duration_s": 0.3},
    ]},
    {"file_path": EPISODES[1][0], "subtasks": [
        {"start_frame": 0, "end_frame": 5, "description": "push the block",
         "target": {"center": [0.6, 0.0, 0.1], "size": [0.05, 0.05, 0.05]}},
    ]},
]


def main():
    records = [episode(e, *ep) for e, ep in enumerate(EPISODES)]
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / SHARD).write_bytes(b"".join(record(r) for r in records))
    (OUT / "features.json").write_text(json.dumps(features_json(), indent=1) + "\n")
    info = dataset_info_json((OUT / SHARD).stat().st_size, len(records))
    (OUT / "dataset_info.json").write_text(json.dumps(info, indent=1) + "\n")
    (OUT / "meta").mkdir(exist_ok=True)
    with open(OUT / "meta" / "subtasks.jsonl", "w") as f:
        for line in SUBTASKS:
            f.write(json.dumps(line) + "\n")

    # Bad variant: the second episode with one payload byte flipped. It lands inside a
    # length-delimited value, so the protobuf still parses and only the CRC can tell.
    bad = bytearray(record(records[1]))
    bad[12 + len(records[1]) // 2] ^= 0x10
    BAD.mkdir(parents=True, exist_ok=True)
    (BAD / SHARD).write_bytes(bytes(bad))
    print("wrote", OUT / SHARD, (OUT / SHARD).stat().st_size, "bytes")


if __name__ == "__main__":
    main()
