#!/usr/bin/env python3
"""Writes tests/fixtures/state_tokens.json: π0.5's discrete state input as openpi builds it.

For each case (an instruction, a raw state, a normalisation) the fixture holds the normalised state,
its 256-way bins and the prompt text, produced by openpi's own code:

- the text and the bins by `openpi.models.tokenizer.PaligemmaTokenizer.tokenize(prompt, state)`,
  run for real. Its SentencePiece model (`gs://big_vision/paligemma_tokenizer.model`) cannot be
  downloaded here, so `sentencepiece.SentencePieceProcessor` is replaced by a recorder that keeps
  the string `tokenize` hands to `encode`: that string is the text, byte for byte. The modules the
  tokenizer file imports only for its other classes (transformers, the FSQ tokenizer) are stubbed.
- the normalisation by the bodies of `openpi.transforms.Normalize._normalize_quantile` and
  `_normalize`, taken from openpi's source with `ast` and executed as they are (importing
  `openpi.transforms` needs torch and openpi-client, which that venv lacks).

Run with the openpi venv (it has numpy and jax, which the tokenizer file imports):

    /work/venvs/openpi/bin/python scripts/make_state_fixture.py [--openpi-src /work/venvs/openpi-src/src]

Token ids are not in the fixture (they need the PaliGemma model); the Rust test tokenises the text
with the repo's fixture tokenizer and checks the slot round-trips to it.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import json
import sys
import tempfile
import types
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
OUT = REPO_ROOT / "tests/fixtures/state_tokens.json"


def stub(name: str, **attrs) -> None:
    module = types.ModuleType(name)
    module.__dict__.update(attrs)
    sys.modules[name] = module
    parent, _, child = name.rpartition(".")
    if parent:
        setattr(importlib.import_module(parent), child, module)


class RecordingProcessor:
    """Stands in for SentencePieceProcessor: keeps what `tokenize` encodes."""

    seen: list[str] = []

    def __init__(self, model_proto=None):
        pass

    def encode(self, text, add_bos=False):
        assert add_bos, "π0.5's state prompt is encoded with BOS"
        RecordingProcessor.seen.append(text)
        return [0]


def openpi_tokenizer(src: Path):
    sys.path.insert(0, str(src))
    stub("sentencepiece", SentencePieceProcessor=RecordingProcessor)
    stub("transformers", AutoProcessor=None)
    stub("openpi.models.utils.fsq_tokenizer")
    empty = Path(tempfile.mkdtemp()) / "paligemma_tokenizer.model"
    empty.write_bytes(b"")
    stub("openpi.shared.download", maybe_download=lambda *a, **k: empty)
    tokenizer = importlib.import_module("openpi.models.tokenizer")
    return tokenizer.PaligemmaTokenizer(max_len=200)


def openpi_normalizers(src: Path):
    """`Normalize._normalize_quantile` and `Normalize._normalize` from openpi's source, unchanged."""
    tree = ast.parse((src / "openpi/transforms.py").read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Normalize")
    wanted = {"_normalize_quantile", "_normalize"}
    methods = [n for n in cls.body if isinstance(n, ast.FunctionDef) and n.name in wanted]
    assert {m.name for m in methods} == wanted, "openpi's Normalize changed"
    for m in methods:
        m.decorator_list = []
    namespace = {"np": np, "NormStats": object}
    exec(compile(ast.Module(body=methods, type_ignores=[]), "openpi/transforms.py", "exec"), namespace)
    return {"quantile": namespace["_normalize_quantile"], "zscore": namespace["_normalize"]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--openpi-src", type=Path, default=Path("/work/venvs/openpi-src/src"))
    args = parser.parse_args()
    tokenizer = openpi_tokenizer(args.openpi_src)
    normalize = openpi_normalizers(args.openpi_src)

    rng = np.random.default_rng(19)
    dims = 8
    q01 = rng.uniform(-2.0, 0.0, dims)
    q99 = q01 + rng.uniform(0.5, 3.0, dims)
    mean = (q01 + q99) / 2 + rng.uniform(-0.1, 0.1, dims)
    std = (q99 - q01) / 4
    stats = types.SimpleNamespace(mean=mean, std=std, q01=q01, q99=q99)

    # Raw states as a reader hands them on: f32 values (parquet and TFRecord store f32).
    inside = rng.uniform(q01, q99).astype(np.float32)
    states = [
        inside,
        q01.astype(np.float32),
        (q01 - 0.5).astype(np.float32),
        (q99 + 0.5).astype(np.float32),
        rng.uniform(q01 - 0.2, q99 + 0.2).astype(np.float32),
        inside[:7],
    ]
    instructions = [
        "pick up the cup",
        "  Put_the_block\nin the bowl  ",
        "move the cup slowly",
        "\tstack the red_block on the blue one\n",
        "",
        "Grasp THE cup, then lift",
    ]
    cases = []
    for i, (instruction, state) in enumerate(zip(instructions, states)):
        for mode in ("quantile", "zscore"):
            # openpi trims the statistics to the state's width (`stats.q01[..., : x.shape[-1]]`).
            normalized = normalize[mode](None, state, stats)
            RecordingProcessor.seen.clear()
            tokenizer.tokenize(instruction, normalized)
            (text,) = RecordingProcessor.seen
            bins = np.digitize(normalized, bins=np.linspace(-1, 1, 256 + 1)[:-1]) - 1
            cases.append(
                {
                    "instruction": instruction,
                    "state": [float(v) for v in state],
                    "normalization": mode,
                    "normalized": [float(v) for v in normalized],
                    "bins": [int(b) for b in bins],
                    "text": text,
                }
            )
            print(f"case {i} {mode}: {text!r}")
    fixture = {
        "source": "openpi src/openpi/models/tokenizer.py PaligemmaTokenizer.tokenize(prompt, state); "
        "src/openpi/transforms.py Normalize; scripts/make_state_fixture.py",
        "stats": {k: [float(v) for v in getattr(stats, k)] for k in ("mean", "std", "q01", "q99")},
        "cases": cases,
    }
    OUT.write_text(json.dumps(fixture, indent=1) + "\n")
    print(f"wrote {OUT.relative_to(REPO_ROOT)} ({len(cases)} cases)")


if __name__ == "__main__":
    main()
