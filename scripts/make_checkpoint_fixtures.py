"""Tiny checkpoints in the PUBLISHED on-disk key layouts that `stpi-convert` must import.

Writes `tests/fixtures/checkpoints/<layout>/` for four layouts (sizes are tiny, key names and file
structure are the real ones). Every file is reopened and listed at the end. See
`tests/fixtures/checkpoints/README.md` for the per-layout summary.

Pinned versions (scripts/requirements-parity.txt): torch 2.9.1, transformers 5.0.0, safetensors 0.8.0,
numpy 2.4.6, Python 3.11. No weights are downloaded: every tensor is seeded random.

Run (from the repo root):
    /work/venvs/parity/bin/python scripts/make_checkpoint_fixtures.py [--dinov2-src DIR]
`--dinov2-src` (optional) is a directory holding the `dinov2` package of facebookresearch/dinov2
(e.g. `git archive HEAD dinov2/models dinov2/layers dinov2/__init__.py | tar -x -C DIR`); when given,
the vggt expected output is ALSO computed with the official torch-hub DinoVisionTransformer and checked
equal to the HF result. The LeRobot cross-check of the pi05 key set is a separate script,
`scripts/check_pi05_keys_lerobot.py` (it needs a lerobot==0.4.4 venv).

Key-layout facts, with their sources
------------------------------------
paligemma/ -- `google/paligemma-3b-pt-224` on the HF hub (written by transformers 4.41, pre-4.52 naming):
  vision_tower.vision_model.{embeddings.patch_embedding.{weight,bias}, embeddings.position_embedding.weight,
      encoder.layers.N.{layer_norm1,layer_norm2,self_attn.{q,k,v,out}_proj,mlp.fc1,mlp.fc2}.{weight,bias},
      post_layernorm.{weight,bias}}
  multi_modal_projector.linear.{weight,bias}
  language_model.model.{embed_tokens.weight, layers.N.{self_attn.{q,k,v,o}_proj.weight,
      mlp.{gate,up,down}_proj.weight, input_layernorm.weight, post_attention_layernorm.weight}, norm.weight}
  NO `language_model.lm_head.weight` (tied to embed_tokens). Evidence: google/gemma.cpp
  `python/convert_from_safetensors.py` ("Tested with: PG1 huggingface.co/google/paligemma-3b-pt-224")
  pops every tensor it reads, never reads an lm_head, and asserts nothing is left over; the embed table
  has 257216 rows (257152 + 64 added by HF). transformers 5.0.0 renames these legacy keys on load via
  `PaliGemmaForConditionalGeneration._checkpoint_conversion_mapping`
  (transformers/models/paligemma/modeling_paligemma.py):
      ^language_model.model -> model.language_model, ^vision_tower -> model.vision_tower,
      ^multi_modal_projector -> model.multi_modal_projector, ^language_model.lm_head -> lm_head
  and ties lm_head.weight to model.language_model.embed_tokens.weight (`_tied_weights_keys`). This
  script proves the fixture by loading it with `from_pretrained` (no missing/unexpected keys).
  Stored bf16 (exercises widening), sharded in two files + `model.safetensors.index.json`.
  The hub config.json leaves many fields to HF defaults (text head_dim 256, vision image_size 224,
  hidden_act gelu_pytorch_tanh, rms_norm_eps / layer_norm_eps 1e-6); the tiny config spells out
  head_dim and image_size because they differ from those defaults.

pi05/ -- `lerobot/pi05_base` (PyTorch conversion of openpi's pi05_base; one model.safetensors, all F32,
  812 tensors at full size, keys WITHOUT a `model.` prefix -- LeRobot's PI05Policy.from_pretrained adds
  it). Sources: huggingface/lerobot `src/lerobot/policies/pi05/modeling_pi05.py` (PaliGemmaWithExpertModel,
  PI05Pytorch, `_fix_pytorch_state_dict_keys`), Physical-Intelligence/openpi
  `examples/convert_jax_model_to_pytorch.py` (writes the keys, saves with safetensors.torch.save_model),
  lerobot issue #2307 / openpi issue #669 (the file lacks ...language_model.embed_tokens.weight).
    paligemma_with_expert.paligemma.model.vision_tower.vision_model.*      (as HF SigLIP, no head)
    paligemma_with_expert.paligemma.model.multi_modal_projector.linear.{weight,bias}
    paligemma_with_expert.paligemma.model.language_model.layers.N.{self_attn.{q,k,v,o}_proj.weight,
        mlp.{gate,up,down}_proj.weight, input_layernorm.weight, post_attention_layernorm.weight}
    paligemma_with_expert.paligemma.model.language_model.norm.weight
    paligemma_with_expert.paligemma.lm_head.weight     (the tied embedding; save_model keeps the
                                                        alphabetically first name, so embed_tokens is dropped)
    paligemma_with_expert.gemma_expert.model.layers.N.{self_attn.{q,k,v,o}_proj.weight,
        mlp.{gate,up,down}_proj.weight,
        input_layernorm.dense.{weight,bias}, post_attention_layernorm.dense.{weight,bias}}   (adaRMS)
    paligemma_with_expert.gemma_expert.model.norm.dense.{weight,bias}                      (adaRMS)
    paligemma_with_expert.gemma_expert.lm_head.weight  (unused [vocab, expert_width] head; the expert's
                                                        embed_tokens is set to None, so nothing is tied)
    action_in_proj.{weight,bias}, action_out_proj.{weight,bias}, time_mlp_in.{weight,bias},
    time_mlp_out.{weight,bias}
  adaRMS norms (openpi transformers_replace GemmaRMSNorm with cond_dim) have NO `weight`: only
  dense = Linear(cond_dim=expert_width -> 3*expert_width, bias); out = x/rms(x) * (1 + scale) + shift,
  [scale, shift, gate] = chunk(dense(cond), 3), residual x + gate * f(out). The expert's q/o projections
  map to/from heads*head_dim = the VLM's, so both share heads, kv_heads, head_dim and depth.

dinov2/ -- `facebook/dinov2-with-registers-large` (HF Dinov2WithRegistersModel.state_dict(), F32, bare keys):
  embeddings.{cls_token, mask_token, register_tokens, position_embeddings,
      patch_embeddings.projection.{weight,bias}},
  encoder.layer.N.{norm1, attention.attention.{query,key,value}, attention.output.dense,
      layer_scale1.lambda1, norm2, mlp.fc1, mlp.fc2, layer_scale2.lambda1}.*, layernorm.{weight,bias}.
  Written with save_pretrained and reloaded with from_pretrained (transformers 5 has no key renaming
  for this model type).

vggt/ -- `facebook/VGGT-1B` model.safetensors: VGGT's aggregator builds its patch embed with
  facebookresearch/vggt `vggt/models/aggregator.py` `__build_patch_embed__` -> `vit_large(img_size=518,
  patch_size=14, num_register_tokens=4, interpolate_antialias=True, interpolate_offset=0.0,
  block_chunks=0, init_values=1.0)` from `vggt/layers/vision_transformer.py`, a copy of
  facebookresearch/dinov2 `dinov2/models/vision_transformer.py` (torch-hub `dinov2_vitl14_reg`). Under
  `aggregator.patch_embed.`:
    cls_token [1,1,C], register_tokens [1,R,C], mask_token [1,C], pos_embed [1, 1 + (img/p)^2, C],
    patch_embed.proj.{weight,bias}, blocks.N.{norm1, attn.qkv (FUSED q|k|v rows), attn.proj, ls1.gamma,
    norm2, mlp.fc1, mlp.fc2, ls2.gamma}.*, norm.{weight,bias}       (block_chunks=0: blocks.N, no chunk level)
  `prepare_tokens_with_masks`: pos_embed covers CLS + patches only; it is added BEFORE the register tokens
  are inserted right after CLS (so registers carry no position), exactly as HF Dinov2WithRegisters.
  Interpolation: hub `interpolate_pos_encoding` resamples with F.interpolate(mode="bicubic",
  antialias=self.interpolate_antialias, size=(H/p, W/p) when interpolate_offset == 0, else
  scale_factor=((H/p + offset)/M, (W/p + offset)/M)). The *_reg hub models and VGGT use antialias=True,
  offset=0.0 -> identical to HF (size=..., bicubic, align_corners=False, antialias=True). The plain
  (non-reg) hub models default to antialias=False, offset=0.1, which HF Dinov2WithRegisters does not
  reproduce. The fixture's expected output is at the NATIVE size only: what is checked is that hub
  DINOv2 (fused qkv, ls*.gamma, pos_embed) == HF Dinov2WithRegistersModel (split qkv, lambda1,
  position_embeddings) on the same weights.
  Also present, to be SKIPPED by the importer (outside the imported sub-tree): aggregator.camera_token,
  aggregator.register_token (note: not ...patch_embed.register_tokens), aggregator.frame_blocks.0.*,
  aggregator.global_blocks.0.attn.qkv.weight, camera_head.token_norm.*.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import torch
import transformers
from safetensors import safe_open
from safetensors.torch import load_file, save_file, save_model
from torch import nn
from transformers import (
    Dinov2WithRegistersConfig,
    Dinov2WithRegistersModel,
    GemmaConfig,
    GemmaForCausalLM,
    PaliGemmaConfig,
    PaliGemmaForConditionalGeneration,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fixture_util import REPO_ROOT, canonicalize_header, describe_file, randomize_  # noqa: E402

OUT = REPO_ROOT / "tests" / "fixtures" / "checkpoints"
GENERATOR = "scripts/make_checkpoint_fixtures.py"


def fresh_dir(name: str) -> Path:
    path = OUT / name
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    return path


def write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")


def tensor_bytes(t: torch.Tensor) -> int:
    return t.numel() * t.element_size()


# --------------------------------------------------------------------------- paligemma

PG_SIZES = dict(
    vision=dict(hidden_size=32, intermediate_size=48, num_hidden_layers=2, num_attention_heads=4, patch_size=14,
                image_size=28),
    text=dict(hidden_size=32, intermediate_size=48, num_hidden_layers=2, num_attention_heads=2,
              num_key_value_heads=1, head_dim=16),
    vocab_size=136,  # like the hub's 257216 = 257152 + 64: the image token sits inside the table
    image_token_index=128,
)


def paligemma_hub_config() -> dict:
    """config.json in the schema of google/paligemma-3b-pt-224 (hub values in comments)."""
    v, t = PG_SIZES["vision"], PG_SIZES["text"]
    n_img = (v["image_size"] // v["patch_size"]) ** 2
    return {
        "architectures": ["PaliGemmaForConditionalGeneration"],
        "bos_token_id": 2,
        "eos_token_id": 1,
        "hidden_size": t["hidden_size"],  # hub: 2048
        "ignore_index": -100,
        "image_token_index": PG_SIZES["image_token_index"],  # hub: 257152
        "model_type": "paligemma",
        "pad_token_id": 0,
        "projection_dim": t["hidden_size"],  # hub: 2048
        "text_config": {
            "head_dim": t["head_dim"],  # hub: absent (HF default 256)
            "hidden_size": t["hidden_size"],  # hub: 2048
            "intermediate_size": t["intermediate_size"],  # hub: 16384
            "model_type": "gemma",
            "num_attention_heads": t["num_attention_heads"],  # hub: 8
            "num_hidden_layers": t["num_hidden_layers"],  # hub: 18
            "num_image_tokens": n_img,  # hub: 256
            "num_key_value_heads": t["num_key_value_heads"],  # hub: 1
            "torch_dtype": "float32",
            "vocab_size": PG_SIZES["vocab_size"],  # hub: 257216
        },
        "torch_dtype": "float32",
        "transformers_version": "4.41.0.dev0",
        "vision_config": {
            "hidden_size": v["hidden_size"],  # hub: 1152
            "image_size": v["image_size"],  # hub: absent (HF default 224)
            "intermediate_size": v["intermediate_size"],  # hub: 4304
            "model_type": "siglip_vision_model",
            "num_attention_heads": v["num_attention_heads"],  # hub: 16
            "num_hidden_layers": v["num_hidden_layers"],  # hub: 27
            "num_image_tokens": n_img,  # hub: 256
            "patch_size": v["patch_size"],  # hub: 14
            "projection_dim": t["hidden_size"],  # hub: 2048
            "projector_hidden_act": "gelu_fast",
            "vision_use_head": False,
        },
        "vocab_size": PG_SIZES["vocab_size"],  # hub: 257216
    }


def legacy_paligemma_key(key: str) -> str | None:
    """transformers >= 4.52 module key -> the hub file's (4.41) key; None = not stored (tied lm_head)."""
    if key == "lm_head.weight":
        return None
    for new, old in (("model.vision_tower.", "vision_tower."),
                     ("model.multi_modal_projector.", "multi_modal_projector."),
                     ("model.language_model.", "language_model.model.")):
        if key.startswith(new):
            return old + key[len(new):]
    raise KeyError(key)


def paligemma_inputs(batch=2):
    v = PG_SIZES["vision"]
    n_img = (v["image_size"] // v["patch_size"]) ** 2
    gen = torch.Generator().manual_seed(1001)
    pixel_values = torch.rand((batch, 3, v["image_size"], v["image_size"]), generator=gen) * 2 - 1
    n_prefix, n_suffix = 4, 3
    text = torch.randint(3, PG_SIZES["image_token_index"], (batch, n_prefix + n_suffix), generator=gen,
                         dtype=torch.int64)
    text[:, 0] = 2  # BOS
    input_ids = torch.cat([torch.full((batch, n_img), PG_SIZES["image_token_index"], dtype=torch.int64), text], 1)
    seq = input_ids.shape[1]
    token_type_ids = torch.zeros((batch, seq), dtype=torch.int64)
    token_type_ids[:, n_img + n_prefix:] = 1
    return {
        "pixel_values": pixel_values,
        "input_ids": input_ids,
        "attention_mask": torch.ones((batch, seq), dtype=torch.int64),
        "token_type_ids": token_type_ids,
        "position_ids": (torch.arange(seq, dtype=torch.int64) + 1).unsqueeze(0).expand(batch, -1).contiguous(),
    }


def make_paligemma() -> list[Path]:
    out = fresh_dir("paligemma")
    hub_cfg = paligemma_hub_config()
    write_json(out / "config.json", hub_cfg)

    config = PaliGemmaConfig.from_dict(hub_cfg)
    model = PaliGemmaForConditionalGeneration(config).eval()
    randomize_(model, seed=1000)
    assert model.lm_head.weight is model.model.language_model.embed_tokens.weight, "lm_head not tied"

    tensors = {}
    for key, value in model.state_dict().items():
        legacy = legacy_paligemma_key(key)
        if legacy is not None:
            tensors[legacy] = value.detach().to(torch.bfloat16).contiguous()
    shard_of = {k: 1 if k.startswith(("vision_tower.", "multi_modal_projector.")) else 2 for k in tensors}
    names = {1: "model-00001-of-00002.safetensors", 2: "model-00002-of-00002.safetensors"}
    for shard, fname in names.items():
        part = {k: v for k, v in sorted(tensors.items()) if shard_of[k] == shard}
        save_file(part, str(out / fname), metadata={"format": "pt"})
    index = {
        "metadata": {"total_size": sum(tensor_bytes(v) for v in tensors.values())},
        "weight_map": {k: names[shard_of[k]] for k in sorted(tensors)},
    }
    write_json(out / "model.safetensors.index.json", index)

    # Proof: transformers 5 loads the legacy layout with nothing missing or unexpected.
    loaded, info = PaliGemmaForConditionalGeneration.from_pretrained(
        str(out), dtype=torch.float32, attn_implementation="eager", output_loading_info=True)
    loaded.eval()
    problems = {k: v for k, v in info.items() if v}
    assert not problems, f"from_pretrained reported {problems}"
    for key, value in loaded.state_dict().items():
        legacy = legacy_paligemma_key(key) or "language_model.model.embed_tokens.weight"
        assert torch.equal(value, tensors[legacy].float()), key
    inputs = paligemma_inputs()
    with torch.no_grad():
        logits = loaded(**inputs, use_cache=False).logits
    save_file({**{f"input.{k}": v for k, v in inputs.items()}, "output.logits": logits},
              str(out / "expected.safetensors"),
              metadata={"generator": GENERATOR, "description": (
                  "PaliGemmaForConditionalGeneration.from_pretrained(this dir, dtype=float32) on the bf16 "
                  "weights widened to f32. Sequence = 4 image tokens (id 128) + BOS + 3 prompt tokens "
                  "(token_type_ids 0: bidirectional prefix) + 3 suffix tokens (token_type_ids 1: causal). "
                  "position_ids 1..S (HF PaliGemma default). lm_head = embed_tokens (tied).")})
    print(f"[paligemma] from_pretrained OK (no missing/unexpected keys); logits max-abs "
          f"{logits.abs().max().item():.4f}")
    return [out / names[1], out / names[2], out / "expected.safetensors"]


# --------------------------------------------------------------------------- pi05

PI05_SIZES = dict(
    vlm=dict(width=32, depth=2, mlp_dim=64, num_heads=2, num_kv_heads=1, head_dim=16),
    expert=dict(width=24, depth=2, mlp_dim=48, num_heads=2, num_kv_heads=1, head_dim=16),
    vision=dict(hidden_size=32, intermediate_size=48, num_hidden_layers=2, num_attention_heads=4, patch_size=14,
                image_size=28),
    vocab_size=128,  # real: 257152 (both lm_heads)
    max_action_dim=32,  # real: 32
)


class AdaRMSNorm(nn.Module):
    """Parameter layout of openpi's patched GemmaRMSNorm(dim, cond_dim): a `dense` and no `weight`."""

    def __init__(self, dim: int, cond_dim: int):
        super().__init__()
        self.dense = nn.Linear(cond_dim, 3 * dim, bias=True)


class PI05Layout(nn.Module):
    """Same attribute tree as LeRobot's PI05Pytorch, so state_dict() keys are the published ones."""

    def __init__(self):
        super().__init__()
        s = PI05_SIZES
        vlm, exp = s["vlm"], s["expert"]
        pg_config = PaliGemmaConfig(
            vision_config=dict(**s["vision"], vision_use_head=False, hidden_act="gelu_pytorch_tanh",
                               layer_norm_eps=1e-6),
            text_config=dict(hidden_size=vlm["width"], intermediate_size=vlm["mlp_dim"],
                             num_hidden_layers=vlm["depth"], num_attention_heads=vlm["num_heads"],
                             num_key_value_heads=vlm["num_kv_heads"], head_dim=vlm["head_dim"],
                             vocab_size=s["vocab_size"], hidden_act="gelu_pytorch_tanh",
                             hidden_activation="gelu_pytorch_tanh"),
            image_token_index=s["vocab_size"],  # as LeRobot: image_token_index = vocab size (out of range)
            vocab_size=s["vocab_size"],
            projection_dim=vlm["width"],
            hidden_size=vlm["width"],
        )
        expert_config = GemmaConfig(
            hidden_size=exp["width"], intermediate_size=exp["mlp_dim"], num_hidden_layers=exp["depth"],
            num_attention_heads=exp["num_heads"], num_key_value_heads=exp["num_kv_heads"],
            head_dim=exp["head_dim"], vocab_size=s["vocab_size"], hidden_act="gelu_pytorch_tanh",
            hidden_activation="gelu_pytorch_tanh")
        self.paligemma_with_expert = nn.Module()
        self.paligemma_with_expert.paligemma = PaliGemmaForConditionalGeneration(pg_config)
        expert = GemmaForCausalLM(expert_config)
        expert.model.embed_tokens = None  # as PaliGemmaWithExpertModel.__init__
        w = exp["width"]
        for layer in expert.model.layers:
            layer.input_layernorm = AdaRMSNorm(w, w)
            layer.post_attention_layernorm = AdaRMSNorm(w, w)
        expert.model.norm = AdaRMSNorm(w, w)
        self.paligemma_with_expert.gemma_expert = expert
        self.action_in_proj = nn.Linear(s["max_action_dim"], w)
        self.action_out_proj = nn.Linear(w, s["max_action_dim"])
        self.time_mlp_in = nn.Linear(w, w)
        self.time_mlp_out = nn.Linear(w, w)


def pi05_config_json() -> dict:
    """LeRobot PI05Config as `PI05Config()._save_pretrained` writes it (lerobot 0.4.4), plus the tiny sizes."""
    s = PI05_SIZES
    return {
        "type": "pi05",
        "n_obs_steps": 1,
        "input_features": {},
        "output_features": {},
        "device": "cpu",
        "use_amp": False,
        "use_peft": False,
        "push_to_hub": False,
        "repo_id": None,
        "private": None,
        "tags": None,
        "license": None,
        "pretrained_path": None,
        "paligemma_variant": "gemma_2b",
        "action_expert_variant": "gemma_300m",
        "dtype": "float32",
        "chunk_size": 50,
        "n_action_steps": 50,
        "max_state_dim": 32,
        "max_action_dim": s["max_action_dim"],
        "num_inference_steps": 10,
        "time_sampling_beta_alpha": 1.5,
        "time_sampling_beta_beta": 1.0,
        "time_sampling_scale": 0.999,
        "time_sampling_offset": 0.001,
        "min_period": 0.004,
        "max_period": 4.0,
        "rtc_config": None,
        "image_resolution": [s["vision"]["image_size"], s["vision"]["image_size"]],
        "empty_cameras": 0,
        "tokenizer_max_length": 200,
        "normalization_mapping": {"VISUAL": "IDENTITY", "STATE": "QUANTILES", "ACTION": "QUANTILES"},
        "gradient_checkpointing": False,
        "compile_model": False,
        "compile_mode": "max-autotune",
        "freeze_vision_encoder": False,
        "train_expert_only": False,
        "optimizer_lr": 2.5e-05,
        "optimizer_betas": [0.9, 0.95],
        "optimizer_eps": 1e-08,
        "optimizer_weight_decay": 0.01,
        "optimizer_grad_clip_norm": 1.0,
        "scheduler_warmup_steps": 1000,
        "scheduler_decay_steps": 30000,
        "scheduler_decay_lr": 2.5e-06,
        # Not part of LeRobot's schema: the real file names variants (gemma_2b / gemma_300m) whose sizes
        # live in code; this fixture's sizes are tiny, so they are spelled out here.
        "stpi_fixture_sizes": {
            "paligemma": {**s["vlm"], "vocab_size": s["vocab_size"]},
            "action_expert": {**s["expert"], "vocab_size": s["vocab_size"]},
            "vision": s["vision"],
        },
    }


def make_pi05() -> list[Path]:
    out = fresh_dir("pi05")
    torch.manual_seed(2000)
    model = PI05Layout().eval()
    randomize_(model, seed=2000)
    pg = model.paligemma_with_expert.paligemma
    assert pg.lm_head.weight is pg.model.language_model.embed_tokens.weight, "paligemma lm_head not tied"
    # openpi's converter saves with save_model, which drops all but the alphabetically first name of
    # a tied tensor -> `paligemma.lm_head.weight` stays, `...language_model.embed_tokens.weight` goes.
    path = out / "model.safetensors"
    save_model(model, str(path), metadata={"format": "pt"})
    write_json(out / "config.json", pi05_config_json())
    with safe_open(str(path), framework="pt") as f:
        keys = set(f.keys())
    assert "paligemma_with_expert.paligemma.lm_head.weight" in keys
    assert "paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight" not in keys
    assert "paligemma_with_expert.gemma_expert.lm_head.weight" in keys
    assert not any(k.startswith("model.") for k in keys)
    d = PI05_SIZES["expert"]["depth"]
    v = PI05_SIZES["vision"]["num_hidden_layers"]
    expected_count = (3 + 16 * v + 2) + 2 + (9 * d + 1) + 1 + (11 * d + 2) + 1 + 8
    assert len(keys) == expected_count, (len(keys), expected_count)
    print(f"[pi05] {len(keys)} tensors (the full-size file has 812 = same formula with 27 vision / 18 "
          f"LM layers)")
    return [path]


# --------------------------------------------------------------------------- dinov2

def dinov2_tiny_config(image_size: int) -> Dinov2WithRegistersConfig:
    return Dinov2WithRegistersConfig(
        hidden_size=32, num_hidden_layers=2, num_attention_heads=4, mlp_ratio=4, hidden_act="gelu",
        layer_norm_eps=1e-6, image_size=image_size, patch_size=14, num_channels=3, qkv_bias=True,
        layerscale_value=1.0, use_swiglu_ffn=False, num_register_tokens=4,
        architectures=["Dinov2WithRegistersModel"], attn_implementation="eager")


def make_dinov2() -> list[Path]:
    out = fresh_dir("dinov2")
    config = dinov2_tiny_config(image_size=42)
    model = Dinov2WithRegistersModel(config).eval()
    randomize_(model, seed=3000, layer_scale_mean=0.5)
    model.save_pretrained(str(out), safe_serialization=True)
    loaded, info = Dinov2WithRegistersModel.from_pretrained(str(out), attn_implementation="eager",
                                                           output_loading_info=True)
    assert not {k: v for k, v in info.items() if v}, info
    loaded.eval()
    gen = torch.Generator().manual_seed(3001)
    pixel_values = torch.randn((2, 3, 42, 42), generator=gen)
    with torch.no_grad():
        hidden = loaded(pixel_values=pixel_values).last_hidden_state
    save_file({"input.pixel_values": pixel_values, "output.last_hidden_state": hidden},
              str(out / "expected.safetensors"),
              metadata={"generator": GENERATOR, "description": (
                  "Dinov2WithRegistersModel.from_pretrained(this dir) at the native 42x42 (3x3 patches, no "
                  "position interpolation). last_hidden_state = layernorm([CLS, 4 registers, 9 patches]).")})
    print(f"[dinov2] from_pretrained OK; last_hidden_state {tuple(hidden.shape)} max-abs "
          f"{hidden.abs().max().item():.4f}")
    return [out / "model.safetensors", out / "expected.safetensors"]


# --------------------------------------------------------------------------- vggt

VGGT_PREFIX = "aggregator.patch_embed."


def hf_to_hub_dinov2(sd: dict[str, torch.Tensor], depth: int) -> dict[str, torch.Tensor]:
    """HF Dinov2WithRegisters state dict -> torch-hub DinoVisionTransformer names (qkv fused)."""
    hub = {
        "cls_token": sd["embeddings.cls_token"],
        "pos_embed": sd["embeddings.position_embeddings"],
        "register_tokens": sd["embeddings.register_tokens"],
        "mask_token": sd["embeddings.mask_token"],
        "patch_embed.proj.weight": sd["embeddings.patch_embeddings.projection.weight"],
        "patch_embed.proj.bias": sd["embeddings.patch_embeddings.projection.bias"],
        "norm.weight": sd["layernorm.weight"],
        "norm.bias": sd["layernorm.bias"],
    }
    for i in range(depth):
        h, b = f"encoder.layer.{i}.", f"blocks.{i}."
        att = h + "attention.attention."
        for p in ("weight", "bias"):
            hub[b + f"attn.qkv.{p}"] = torch.cat([sd[att + f"query.{p}"], sd[att + f"key.{p}"],
                                                  sd[att + f"value.{p}"]], dim=0)
            hub[b + f"attn.proj.{p}"] = sd[h + f"attention.output.dense.{p}"]
            hub[b + f"norm1.{p}"] = sd[h + f"norm1.{p}"]
            hub[b + f"norm2.{p}"] = sd[h + f"norm2.{p}"]
            hub[b + f"mlp.fc1.{p}"] = sd[h + f"mlp.fc1.{p}"]
            hub[b + f"mlp.fc2.{p}"] = sd[h + f"mlp.fc2.{p}"]
        hub[b + "ls1.gamma"] = sd[h + "layer_scale1.lambda1"]
        hub[b + "ls2.gamma"] = sd[h + "layer_scale2.lambda1"]
    return {k: v.detach().clone().contiguous() for k, v in hub.items()}


def hub_to_hf_dinov2(hub: dict[str, torch.Tensor], depth: int, dim: int) -> dict[str, torch.Tensor]:
    """The inverse, splitting the fused qkv rows [q; k; v] (dinov2 Attention: reshape(B, N, 3, H, C/H))."""
    sd = {
        "embeddings.cls_token": hub["cls_token"],
        "embeddings.position_embeddings": hub["pos_embed"],
        "embeddings.register_tokens": hub["register_tokens"],
        "embeddings.mask_token": hub["mask_token"],
        "embeddings.patch_embeddings.projection.weight": hub["patch_embed.proj.weight"],
        "embeddings.patch_embeddings.projection.bias": hub["patch_embed.proj.bias"],
        "layernorm.weight": hub["norm.weight"],
        "layernorm.bias": hub["norm.bias"],
    }
    for i in range(depth):
        h, b = f"encoder.layer.{i}.", f"blocks.{i}."
        att = h + "attention.attention."
        for p in ("weight", "bias"):
            q, k, v = hub[b + f"attn.qkv.{p}"].split(dim, dim=0)
            sd[att + f"query.{p}"], sd[att + f"key.{p}"], sd[att + f"value.{p}"] = q, k, v
            sd[h + f"attention.output.dense.{p}"] = hub[b + f"attn.proj.{p}"]
            sd[h + f"norm1.{p}"] = hub[b + f"norm1.{p}"]
            sd[h + f"norm2.{p}"] = hub[b + f"norm2.{p}"]
            sd[h + f"mlp.fc1.{p}"] = hub[b + f"mlp.fc1.{p}"]
            sd[h + f"mlp.fc2.{p}"] = hub[b + f"mlp.fc2.{p}"]
        sd[h + "layer_scale1.lambda1"] = hub[b + "ls1.gamma"]
        sd[h + "layer_scale2.lambda1"] = hub[b + "ls2.gamma"]
    return sd


def hub_dinov2_reference(dinov2_src: Path, hub: dict, config: Dinov2WithRegistersConfig, pixel_values):
    """Run facebookresearch/dinov2's own DinoVisionTransformer (as VGGT builds it) on the hub weights."""
    sys.path.insert(0, str(dinov2_src))
    from functools import partial

    from dinov2.layers import MemEffAttention, NestedTensorBlock
    from dinov2.models.vision_transformer import DinoVisionTransformer

    vit = DinoVisionTransformer(
        img_size=config.image_size, patch_size=config.patch_size, embed_dim=config.hidden_size,
        depth=config.num_hidden_layers, num_heads=config.num_attention_heads, mlp_ratio=config.mlp_ratio,
        block_fn=partial(NestedTensorBlock, attn_class=MemEffAttention), num_register_tokens=4,
        interpolate_antialias=True, interpolate_offset=0.0, block_chunks=0, init_values=1.0).eval()
    vit.load_state_dict(hub, strict=True)
    with torch.no_grad():
        out = vit.forward_features(pixel_values)
    return torch.cat([out["x_norm_clstoken"][:, None], out["x_norm_regtokens"], out["x_norm_patchtokens"]], 1)


def make_vggt(dinov2_src: Path | None) -> list[Path]:
    out = fresh_dir("vggt")
    config = dinov2_tiny_config(image_size=42)
    depth, dim = config.num_hidden_layers, config.hidden_size
    source = Dinov2WithRegistersModel(config).eval()
    randomize_(source, seed=4000, layer_scale_mean=0.5)
    hub = hf_to_hub_dinov2(source.state_dict(), depth)

    gen = torch.Generator().manual_seed(4001)
    rand = lambda *shape: torch.randn(*shape, generator=gen) * 0.2  # noqa: E731
    outside = {  # other VGGT-1B tensors: the importer must skip these
        "aggregator.camera_token": rand(1, 2, 1, dim),
        "aggregator.register_token": rand(1, 2, 4, dim),
        "aggregator.frame_blocks.0.norm1.weight": 1 + rand(dim),
        "aggregator.frame_blocks.0.attn.q_norm.weight": 1 + rand(dim // config.num_attention_heads),
        "aggregator.global_blocks.0.attn.qkv.weight": rand(3 * dim, dim),
        "camera_head.token_norm.weight": 1 + rand(2 * dim),
    }
    tensors = {VGGT_PREFIX + k: v for k, v in hub.items()} | outside
    save_file(dict(sorted(tensors.items())), str(out / "model.safetensors"), metadata={"format": "pt"})
    write_json(out / "config.json", {
        # VGGT(PyTorchModelHubMixin) writes its __init__ kwargs: img_size 518, patch_size 14, embed_dim 1024.
        "img_size": config.image_size,
        "patch_size": config.patch_size,
        "embed_dim": dim,
        "enable_camera": True,
        "enable_point": True,
        "enable_depth": True,
        "enable_track": True,
        # Not in VGGT's schema: the real patch embed is fixed by code to dinov2_vitl14_reg (depth 24,
        # 16 heads, mlp_ratio 4, 4 registers, LN eps 1e-6, interpolate antialias=True offset=0.0).
        "stpi_fixture_sizes": {
            "patch_embed": "dinov2_vit_tiny_reg", "depth": depth, "num_heads": config.num_attention_heads,
            "mlp_ratio": config.mlp_ratio, "num_register_tokens": 4, "layer_norm_eps": 1e-6,
            "interpolate_antialias": True, "interpolate_offset": 0.0,
        },
    })

    # Expected output: the same weights, split back into HF Dinov2WithRegistersModel, at the native size.
    reloaded = load_file(str(out / "model.safetensors"))
    hub_back = {k[len(VGGT_PREFIX):]: v for k, v in reloaded.items() if k.startswith(VGGT_PREFIX)}
    hf = Dinov2WithRegistersModel(config).eval()
    hf.load_state_dict(hub_to_hf_dinov2(hub_back, depth, dim), strict=True)
    for k, v in source.state_dict().items():
        assert torch.equal(v, hf.state_dict()[k]), k
    pixel_values = torch.randn((2, 3, 42, 42), generator=gen)
    with torch.no_grad():
        hidden = hf(pixel_values=pixel_values).last_hidden_state
    checked = "HF only"
    if dinov2_src is not None:
        ref = hub_dinov2_reference(dinov2_src, hub_back, config, pixel_values)
        diff = (ref - hidden).abs().max().item()
        assert diff < 1e-5, f"hub DINOv2 != HF Dinov2WithRegisters: {diff}"
        checked = f"hub DinoVisionTransformer == HF (max diff {diff:.2e})"
    save_file({"input.pixel_values": pixel_values, "output.last_hidden_state": hidden},
              str(out / "expected.safetensors"),
              metadata={"generator": GENERATOR, "description": (
                  "aggregator.patch_embed.* (torch-hub DINOv2 layout, fused qkv) split into HF "
                  "Dinov2WithRegistersModel and run at the native 42x42 (3x3 patches, no interpolation). "
                  "last_hidden_state = norm([CLS, 4 registers, 9 patches]) = hub forward_features "
                  "[x_norm_clstoken, x_norm_regtokens, x_norm_patchtokens]. " + checked)})
    print(f"[vggt] {len(hub)} patch_embed tensors + {len(outside)} outside; expected via HF; {checked}; "
          f"max-abs {hidden.abs().max().item():.4f}")
    return [out / "model.safetensors", out / "expected.safetensors"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dinov2-src", type=Path, default=None,
                        help="dir containing facebookresearch/dinov2's `dinov2` package (optional check)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    transformers.logging.disable_progress_bar()
    print(f"torch {torch.__version__}, transformers {transformers.__version__}")
    OUT.mkdir(parents=True, exist_ok=True)
    files = make_paligemma() + make_pi05() + make_dinov2() + make_vggt(args.dinov2_src)
    print()
    for path in files:
        print(describe_file(path, show_keys=3))
    for path in sorted(OUT.rglob("*")):
        if path.is_file():
            if path.suffix == ".safetensors":
                canonicalize_header(path)
            path.chmod(0o644)
    total = sum(p.stat().st_size for p in OUT.rglob("*") if p.is_file())
    print(f"total {total} bytes under {OUT.relative_to(REPO_ROOT)}")
    assert total < 1_500_000, total


if __name__ == "__main__":
    main()
