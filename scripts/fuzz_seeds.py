#!/usr/bin/env python3
"""Writes the fuzz seeds that are not fixtures already (fuzz/seeds/<target>/), with the Python
standard library only:

- tf_example/droid-episode-1.pb: the payload of the second (smaller) record of the DROID RLDS
  fixture, so the tf_example target starts past the TFRecord CRCs that stop most mutations;
- safetensors/small.safetensors: a few hundred bytes in the layout of the VGGT fixture (one
  qkv bias to be row-split, an f32, a bf16 and an i64 tensor), a denser start for mutating the
  header than the 200 KB fixture;
- ../regressions/safetensors/scalar-qkv.safetensors: that layout with the qkv bias a scalar,
  which the import's row split indexed past (found by reading `loader.rs`, kept as a
  regression input like the fuzzer's finds).

Run from anywhere: `python3 scripts/fuzz_seeds.py`. Output is deterministic.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SEEDS = ROOT / "fuzz" / "seeds"


def tfrecord_payloads(path: Path) -> list[bytes]:
    """Record payloads of a TFRecord file (u64 length, u32 CRC, data, u32 CRC per record)."""
    data = path.read_bytes()
    out, offset = [], 0
    while offset < len(data):
        (length,) = struct.unpack_from("<Q", data, offset)
        out.append(data[offset + 12 : offset + 12 + length])
        offset += 16 + length
    return out


def safetensors(tensors: list[tuple[str, str, list[int], bytes]]) -> bytes:
    """A safetensors file: u64 header length, JSON header, then the tensors' bytes in order."""
    header, body = {"__metadata__": {"format": "pt"}}, b""
    for name, dtype, shape, data in tensors:
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(body), len(body) + len(data)]}
        body += data
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)  # the format pads the header to 8 bytes
    return struct.pack("<Q", len(text)) + text + body


def main() -> None:
    droid = ROOT / "datasets/droid_rlds/droid/1.0.1/droid-train.tfrecord-00000-of-00001"
    (SEEDS / "tf_example").mkdir(parents=True, exist_ok=True)
    (SEEDS / "tf_example" / "droid-episode-1.pb").write_bytes(tfrecord_payloads(droid)[1])

    prefix = "aggregator.patch_embed."
    small = safetensors(
        [
            (prefix + "blocks.0.attn.qkv.bias", "F32", [6], struct.pack("<6f", *range(6))),
            (prefix + "blocks.0.ls1.gamma", "BF16", [2], bytes([0x80, 0x3F, 0x00, 0x40])),
            (prefix + "norm.weight", "F32", [2], struct.pack("<2f", 1.0, -1.0)),
            ("aggregator.frame_idx", "I64", [2], struct.pack("<2q", 0, 1)),
        ]
    )
    (SEEDS / "safetensors").mkdir(parents=True, exist_ok=True)
    (SEEDS / "safetensors" / "small.safetensors").write_bytes(small)

    scalar = safetensors([(prefix + "blocks.0.attn.qkv.bias", "F32", [], struct.pack("<f", 1.0))])
    regressions = ROOT / "fuzz" / "regressions" / "safetensors"
    regressions.mkdir(parents=True, exist_ok=True)
    (regressions / "scalar-qkv.safetensors").write_bytes(scalar)


if __name__ == "__main__":
    main()
