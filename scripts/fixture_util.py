"""Helpers shared by the fixture generators in this folder (not run on its own).

Only used by `make_parity_fixtures.py` and `make_checkpoint_fixtures.py`; see their docstrings for the
pinned versions and how to run them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

REPO_ROOT = Path(__file__).resolve().parent.parent


def _is_rms_norm(module: nn.Module) -> bool:
    # Gemma's RMSNorm computes x_normed * (1 + w); its class name is all we can rely on across versions.
    return type(module).__name__.endswith("RMSNorm")


def randomize_(model: nn.Module, seed: int, layer_scale_mean: float = 0.5) -> None:
    """Overwrite every parameter of `model` with seeded random values.

    Nothing keeps an init that could hide a bug: LayerNorm scales are 1 + N(0, 0.2), Gemma RMSNorm
    weights (applied as 1 + w) are N(0, 0.2), biases N(0, 0.1), linear/conv weights
    N(0, clip(1/sqrt(fan_in), 0.05, 0.2)), embeddings and learned tokens N(0, 0.2), layer-scale
    vectors `layer_scale_mean` + N(0, 0.2). Tied parameters are filled once (they are the same tensor).
    """
    gen = torch.Generator().manual_seed(seed)

    def normal(shape, std, mean=0.0):
        return torch.randn(shape, generator=gen, dtype=torch.float32) * std + mean

    done: set[int] = set()
    with torch.no_grad():
        for mod_name, module in model.named_modules():
            for p_name, param in module.named_parameters(recurse=False):
                if id(param) in done:
                    continue
                done.add(id(param))
                shape = param.shape
                full = f"{mod_name}.{p_name}" if mod_name else p_name
                if isinstance(module, nn.LayerNorm):
                    value = normal(shape, 0.2, 1.0) if p_name == "weight" else normal(shape, 0.1)
                elif _is_rms_norm(module):
                    value = normal(shape, 0.2)
                elif isinstance(module, (nn.Linear, nn.Conv2d)) and p_name == "weight":
                    fan_in = math.prod(shape[1:])
                    value = normal(shape, min(0.2, max(0.05, 1.0 / math.sqrt(fan_in))))
                elif p_name == "bias":
                    value = normal(shape, 0.1)
                elif "lambda1" in p_name or p_name == "gamma" or "layer_scale" in full:
                    value = normal(shape, 0.2, layer_scale_mean)
                else:  # embeddings, cls / register / mask tokens, position embeddings
                    value = normal(shape, 0.2)
                param.copy_(value.to(param.dtype))
    check_no_trivial_params(model)


def check_no_trivial_params(model: nn.Module) -> None:
    for name, param in model.named_parameters():
        flat = param.detach().float().flatten()
        if flat.numel() > 1 and bool((flat == flat[0]).all()):
            raise AssertionError(f"parameter {name} is constant ({flat[0].item()}); randomization missed it")


def state_dict_tensors(model: nn.Module) -> dict[str, torch.Tensor]:
    """`model.state_dict()` with every entry an independent contiguous f32/int copy.

    Tied weights appear under every key `state_dict()` lists (safetensors refuses shared storage, so
    each key gets its own copy).
    """
    return {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}


def config_json(config) -> str:
    return json.dumps(config.to_dict(), sort_keys=True, default=str)


def write_safetensors(path: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(path), metadata=metadata)
    canonicalize_header(path)


def canonicalize_header(path: Path) -> None:
    """Sort the `__metadata__` entries of a safetensors header in place.

    The safetensors writer emits `__metadata__` in hash-map order, which changes from run to run; sorting
    it makes regenerated files byte-identical. Only key order changes, so the header length and all
    data offsets stay the same.
    """
    raw = path.read_bytes()
    n = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8:8 + n])
    if "__metadata__" not in header:
        return
    ordered = {"__metadata__": dict(sorted(header.pop("__metadata__").items()))}
    ordered.update(header)
    text = json.dumps(ordered, separators=(",", ":"), ensure_ascii=False).encode()
    assert len(text) <= n, "canonical header longer than the original"
    text = text + b" " * (n - len(text))
    path.write_bytes(raw[:8] + text + raw[8 + n:])


def describe_file(path: Path, show_keys: int = 6) -> str:
    """Reopen a written file and summarise it (proves it round-trips)."""
    lines = []
    with safe_open(str(path), framework="pt") as f:
        keys = list(f.keys())
        meta = f.metadata() or {}
        lines.append(f"{path.relative_to(REPO_ROOT)}: {path.stat().st_size} bytes, {len(keys)} tensors, "
                     f"metadata keys {sorted(meta)}")
        for k in keys[:show_keys]:
            t = f.get_slice(k)
            lines.append(f"    {k} {t.get_dtype()} {t.get_shape()}")
        if len(keys) > show_keys:
            lines.append(f"    ... {len(keys) - show_keys} more")
    return "\n".join(lines)
