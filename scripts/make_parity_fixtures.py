"""Reference outputs of tiny random-weight HF models, for the Rust parity tests.

Writes one safetensors file per case into `tests/fixtures/parity/`. Each file holds
  * `param.<key>`   every entry of the HF model's `state_dict()`, under its exact HF key (tied weights
                    appear under each key state_dict() lists, as separate copies);
  * `input.<name>`  the forward's inputs;
  * `output.<name>` the forward's outputs;
and a `__metadata__` header with `kind` (gemma | siglip | dinov2 | paligemma), `config` (JSON of the
HF `config.to_dict()`), `case` (the file stem) and `description`.

kind       HF class                             inputs                                     outputs
gemma      GemmaForCausalLM                     input_ids i64 [B,S] (+ position_ids)        logits
siglip     SiglipVisionModel                    pixel_values f32 [B,3,H,W]                  last_hidden_state
dinov2     Dinov2WithRegistersModel             pixel_values f32 [B,3,H,W]                  last_hidden_state
paligemma  PaliGemmaForConditionalGeneration    pixel_values, input_ids, attention_mask,    logits
                                                token_type_ids, position_ids

Everything is float32, eval mode, eager attention, fixed seeds, no model download (configs are built
here). All parameters are randomised (see `fixture_util.randomize_`): no zero bias, unit norm or
identity layer-scale can hide a bug. Suggested tolerance on the Rust side: 1e-4 absolute on outputs of
max-abs O(1..10) (the script prints each case's max-abs).

Pinned versions (scripts/requirements-parity.txt): torch 2.9.1, transformers 5.0.0, safetensors 0.8.0,
numpy 2.4.6, Python 3.11.

Run (from the repo root):
    /work/venvs/parity/bin/python scripts/make_parity_fixtures.py

Newer transformers renamed modules (5.x after 5.0: SigLIP lost its `vision_model.` level, in
SigLIP and PaliGemma alike; DINOv2's attention became `{q,k,v,o}_proj` in `state_dict()` while
`save_pretrained` still writes the legacy names). The fixtures of the newest release live beside the
5.0.0 ones, one case per model class plus, where `save_pretrained` writes other names than
`state_dict()` lists, a `<case>_saved` variant whose params carry them (reloaded with
`from_pretrained` to prove them):
    PYTHONPATH=/work/venvs/tf-5.27.1 /work/venvs/lerobot/bin/python scripts/make_parity_fixtures.py \
        --out-dir tests/fixtures/parity/transformers-5.27.1 --saved-keys \
        --only gemma_gqa,siglip_28,dinov2_native,paligemma_tiny
(`/work/venvs/tf-5.27.1` is `pip install --target` of transformers==5.27.1 and its dependencies,
run by an interpreter that has torch and safetensors.)
Reruns reproduce the files byte for byte on the same versions (the safetensors header's
`__metadata__` is written in sorted order, see `fixture_util.canonicalize_header`). Each file is
reloaded from its own config + params after writing and rerun; the outputs must be identical.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from pathlib import Path

import torch
import torch.nn.functional as F
import transformers
from transformers import (
    Dinov2WithRegistersConfig,
    Dinov2WithRegistersModel,
    GemmaConfig,
    GemmaForCausalLM,
    PaliGemmaConfig,
    PaliGemmaForConditionalGeneration,
    SiglipVisionConfig,
    SiglipVisionModel,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fixture_util import (  # noqa: E402
    REPO_ROOT,
    config_json,
    describe_file,
    randomize_,
    state_dict_tensors,
    write_safetensors,
)

OPTIONS = argparse.Namespace(
    out_dir=REPO_ROOT / "tests" / "fixtures" / "parity", only=None, saved_keys=False
)


def gemma_config(**overrides) -> GemmaConfig:
    base = dict(
        vocab_size=128,
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=4,
        num_key_value_heads=1,
        head_dim=16,
        # transformers 5 reads `hidden_act`; `hidden_activation` is the name in older/hub configs. Both set.
        hidden_act="gelu_pytorch_tanh",
        hidden_activation="gelu_pytorch_tanh",
        rms_norm_eps=1e-6,
        max_position_embeddings=128,
        attn_implementation="eager",
    )
    base.update(overrides)
    return GemmaConfig(**base)


def siglip_config(**overrides) -> SiglipVisionConfig:
    base = dict(
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=4,
        num_channels=3,
        patch_size=14,
        image_size=28,
        hidden_act="gelu_pytorch_tanh",
        layer_norm_eps=1e-6,
        vision_use_head=False,  # as in PaliGemma: no attention-pooling head
        attn_implementation="eager",
    )
    base.update(overrides)
    return SiglipVisionConfig(**base)


def dinov2_config(**overrides) -> Dinov2WithRegistersConfig:
    base = dict(
        hidden_size=32,
        num_hidden_layers=2,
        num_attention_heads=4,
        mlp_ratio=2,
        hidden_act="gelu",
        layer_norm_eps=1e-6,
        image_size=28,
        patch_size=14,
        num_channels=3,
        qkv_bias=True,
        layerscale_value=0.5,
        use_swiglu_ffn=False,
        num_register_tokens=4,
        attn_implementation="eager",
    )
    base.update(overrides)
    return Dinov2WithRegistersConfig(**base)


@contextlib.contextmanager
def record_interpolate():
    """Record every F.interpolate call made during a forward (to prove HF's pos-embed resampling)."""
    calls = []
    original = F.interpolate

    def wrapper(*args, **kwargs):
        calls.append({"in_shape": tuple(args[0].shape), **{k: v for k, v in kwargs.items()}})
        return original(*args, **kwargs)

    F.interpolate = wrapper
    torch.nn.functional.interpolate = wrapper
    try:
        yield calls
    finally:
        F.interpolate = original
        torch.nn.functional.interpolate = original


def saved_tensors(model) -> dict[str, torch.Tensor]:
    """The tensors `save_pretrained` writes, under the names it writes them."""
    from safetensors.torch import load_file

    with tempfile.TemporaryDirectory() as tmp:
        model.save_pretrained(tmp, max_shard_size="1GB")
        return load_file(str(Path(tmp) / "model.safetensors"))


def flatten(lists: list[list[Path]]) -> list[Path]:
    return [path for paths in lists for path in paths]


def save_case(case: str, kind: str, model, inputs: dict, outputs: dict, description: str) -> list[Path]:
    if OPTIONS.only is not None and case not in OPTIONS.only:
        return []
    paths = [write_case(case, kind, model, state_dict_tensors(model), "state_dict", inputs, outputs,
                        description)]
    saved = saved_tensors(model) if OPTIONS.saved_keys else {}
    # Only where save_pretrained renames something; leaving a tied head out is no renaming.
    if not set(saved) <= set(model.state_dict()):
        paths.append(write_case(f"{case}_saved", kind, model, saved, "save_pretrained",
                                inputs, outputs, description + " (params as save_pretrained names them)"))
    return paths


def write_case(case: str, kind: str, model, params: dict, keys: str, inputs: dict, outputs: dict,
               description: str) -> Path:
    tensors = {f"param.{k}": v for k, v in params.items()}
    tensors.update({f"input.{k}": v for k, v in inputs.items()})
    tensors.update({f"output.{k}": v.detach().float() for k, v in outputs.items()})
    meta = {
        "kind": kind,
        "case": case,
        "config": config_json(model.config),
        "description": description,
        "keys": keys,
        "generator": "scripts/make_parity_fixtures.py",
        "versions": f"torch {torch.__version__}, transformers {transformers.__version__}",
    }
    path = OPTIONS.out_dir / f"{case}.safetensors"
    write_safetensors(path, tensors, meta)
    for k, v in outputs.items():
        print(f"[{case}] output.{k} shape {tuple(v.shape)} max-abs {v.abs().max().item():.4f}")
    return path


# --------------------------------------------------------------------------- gemma


def gemma_case(case: str, config: GemmaConfig, seed: int, description: str, position_ids=None):
    torch.manual_seed(seed)
    model = GemmaForCausalLM(config).eval()
    randomize_(model, seed)
    gen = torch.Generator().manual_seed(seed + 1)
    batch, seq = 2, 8
    input_ids = torch.randint(0, config.vocab_size, (batch, seq), generator=gen, dtype=torch.int64)
    inputs = {"input_ids": input_ids}
    kwargs = {}
    if position_ids is not None:
        # transformers 5 treats gaps in position_ids as *packed sequences* (block-diagonal mask) when no
        # attention_mask and no cache are given (masking_utils.find_packed_sequence_indices). An explicit
        # all-ones attention_mask switches that heuristic off, so the mask stays plain causal.
        attention_mask = torch.ones((batch, seq), dtype=torch.int64)
        inputs["position_ids"] = position_ids
        inputs["attention_mask"] = attention_mask
        kwargs = {"position_ids": position_ids, "attention_mask": attention_mask}
    with torch.no_grad():
        out = model(input_ids=input_ids, use_cache=False, **kwargs)
        if position_ids is not None:
            # Cross-check: with a cache HF never applies the packed heuristic either.
            cached = model(input_ids=input_ids, position_ids=position_ids, use_cache=True)
            assert torch.allclose(out.logits, cached.logits, atol=1e-6), "mask is not plain causal"
            packed = model(input_ids=input_ids, position_ids=position_ids, use_cache=False)
            assert not torch.allclose(out.logits, packed.logits, atol=1e-3), "packed heuristic not avoided"
    return save_case(case, "gemma", model, inputs, {"logits": out.logits}, description)


def gemma_cases():
    paths = []
    paths.extend(gemma_case(
        "gemma_mqa",
        gemma_config(num_attention_heads=4, num_key_value_heads=1, head_dim=16, hidden_size=32),
        seed=100,
        description=(
            "GemmaForCausalLM, hidden 32, 4 query heads, 1 KV head (multi-query, as Gemma-2B / 300M), "
            "head_dim 16 (4*16 = 64 != 32), MLP 64, 2 layers, vocab 128, tied lm_head. Full causal attention, "
            "no padding, default positions 0..S-1. Embeddings are scaled by sqrt(hidden); RMSNorm is "
            "x/rms * (1 + w) with eps 1e-6; MLP is gelu_tanh(gate) * up -> down."
        ),
    ))
    paths.extend(gemma_case(
        "gemma_gqa",
        gemma_config(num_attention_heads=4, num_key_value_heads=2, head_dim=16, hidden_size=48,
                     intermediate_size=56),
        seed=200,
        description=(
            "GemmaForCausalLM, hidden 48, 4 query heads sharing 2 KV heads (grouped: query head h uses "
            "KV head h // 2), head_dim 16 != hidden/heads = 12, MLP 56, 2 layers, vocab 128. Full causal, "
            "no padding, default positions."
        ),
    ))
    position_ids = torch.tensor([[3, 4, 5, 6, 9, 10, 11, 12], [5, 6, 7, 8, 9, 10, 15, 16]], dtype=torch.int64)
    paths.extend(gemma_case(
        "gemma_position_ids",
        gemma_config(num_attention_heads=4, num_key_value_heads=1, head_dim=16, hidden_size=32),
        seed=300,
        position_ids=position_ids,
        description=(
            "Same shape as gemma_mqa, different weights, with explicit non-contiguous input.position_ids "
            "(starting at 3 / 5, with gaps, different per row) passed to the forward. RoPE (theta 10000, "
            "split-half rotation) uses these positions; the attention mask stays plain causal over the "
            "sequence index. input.attention_mask (all ones, no padding) is also passed: without it "
            "transformers 5 would read the position gaps as packed-sequence boundaries and block the "
            "attention across them."
        ),
    ))
    return paths


# --------------------------------------------------------------------------- siglip


def siglip_case(case: str, config: SiglipVisionConfig, seed: int, description: str):
    torch.manual_seed(seed)
    model = SiglipVisionModel(config).eval()
    randomize_(model, seed)
    gen = torch.Generator().manual_seed(seed + 1)
    pixel_values = torch.rand((2, 3, config.image_size, config.image_size), generator=gen) * 2 - 1
    with record_interpolate() as calls:
        with torch.no_grad():
            out = model(pixel_values=pixel_values)
    assert not calls, f"SigLIP unexpectedly interpolated: {calls}"
    return save_case(case, "siglip", model, {"pixel_values": pixel_values},
                     {"last_hidden_state": out.last_hidden_state}, description)


def siglip_cases():
    return flatten([
        siglip_case(
            "siglip_28",
            siglip_config(image_size=28),
            seed=400,
            description=(
                "SiglipVisionModel without pooling head: patch 14 conv (bias) -> + learned position "
                "embedding (4 positions) -> 2 pre-LN encoder layers (LN eps 1e-6, 4 heads of 8, "
                "gelu_tanh MLP 64) -> post_layernorm. Input 28x28 in [-1, 1] = config image_size, so no "
                "position interpolation (interpolate_pos_encoding=False). Output last_hidden_state [2, 4, 32] "
                "(after post_layernorm)."
            ),
        ),
        siglip_case(
            "siglip_42",
            siglip_config(image_size=42, hidden_size=32, intermediate_size=48, num_attention_heads=2),
            seed=500,
            description=(
                "SiglipVisionModel, second config: image_size 42 (3x3 = 9 patches of 14), hidden 32, "
                "2 heads of 16, MLP 48, 2 layers, no head. Input 42x42 in [-1, 1] matches the config. "
                "Output last_hidden_state [2, 9, 32]."
            ),
        ),
    ])


# --------------------------------------------------------------------------- dinov2


def dinov2_case(case: str, config: Dinov2WithRegistersConfig, seed: int, hw: tuple[int, int],
                expect_interp: bool, description: str):
    torch.manual_seed(seed)
    model = Dinov2WithRegistersModel(config).eval()
    randomize_(model, seed, layer_scale_mean=0.5)
    gen = torch.Generator().manual_seed(seed + 1)
    pixel_values = torch.randn((2, 3, *hw), generator=gen)
    with record_interpolate() as calls:
        with torch.no_grad():
            out = model(pixel_values=pixel_values)
    if expect_interp:
        assert len(calls) == 1, calls
        call = calls[0]
        grid = config.image_size // config.patch_size
        assert call["mode"] == "bicubic" and call["antialias"] is True and call["align_corners"] is False, call
        assert call["in_shape"] == (1, config.hidden_size, grid, grid), call
        assert tuple(call["size"]) == (hw[0] // config.patch_size, hw[1] // config.patch_size), call
        assert "scale_factor" not in call or call["scale_factor"] is None, call
        print(f"[{case}] HF interpolated the position grid {grid}x{grid} -> {tuple(call['size'])} with "
              f"mode={call['mode']} antialias={call['antialias']} align_corners={call['align_corners']}")
    else:
        assert not calls, f"unexpected interpolation: {calls}"
    return save_case(case, "dinov2", model, {"pixel_values": pixel_values},
                     {"last_hidden_state": out.last_hidden_state}, description)


DINOV2_COMMON = (
    "Dinov2WithRegistersModel: patch 14 conv -> prepend CLS -> + position embedding (CLS + patch grid "
    "only) -> insert 4 register tokens after CLS (registers get no position embedding) -> 2 pre-LN layers "
    "(LN eps 1e-6, 4 heads of 8, exact-erf GELU MLP 64, layer-scale lambda1 ~ 0.5 + N(0, 0.2)) -> "
    "final layernorm. Output last_hidden_state [2, 1 + 4 + patches, 32] = [CLS, 4 registers, patches "
    "row-major]. "
)


def dinov2_cases():
    return flatten([
        dinov2_case(
            "dinov2_native",
            dinov2_config(image_size=28),
            seed=600,
            hw=(28, 28),
            expect_interp=False,
            description=DINOV2_COMMON + "Input 28x28 = config image_size (2x2 grid): position embedding "
            "used as is, no interpolation.",
        ),
        dinov2_case(
            "dinov2_interp_up",
            dinov2_config(image_size=28),
            seed=700,
            hw=(42, 56),
            expect_interp=True,
            description=DINOV2_COMMON + "Config image_size 28 (2x2 position grid), input 42x56 (3x4 patch "
            "grid, non-square): HF resamples the patch position grid with F.interpolate(size=(3, 4), "
            "mode='bicubic', align_corners=False, antialias=True) in float32; the CLS position is kept. "
            "NB: antialias=True selects PyTorch's separable AA kernel (cubic a = -0.5, weights "
            "renormalised at the borders), which differs from plain bicubic (a = -0.75, clamped taps) "
            "even when upsampling.",
        ),
        dinov2_case(
            "dinov2_interp_down",
            dinov2_config(image_size=70),
            seed=800,
            hw=(28, 42),
            expect_interp=True,
            description=DINOV2_COMMON + "Config image_size 70 (5x5 position grid), input 28x42 (2x3 grid): "
            "position grid DOWN-sampled 5x5 -> 2x3 by F.interpolate(size=(2, 3), mode='bicubic', "
            "align_corners=False, antialias=True); with antialias the kernel support widens by the "
            "downscale factor. This is the real use: DINOv2-L/14 is configured for 518 (37x37) and runs "
            "at 224 (16x16).",
        ),
    ])


# --------------------------------------------------------------------------- paligemma


def paligemma_cases():
    seed = 900
    vocab = 128
    image_token = vocab - 1
    text = dict(
        vocab_size=vocab,
        hidden_size=32,
        intermediate_size=48,
        num_hidden_layers=2,
        num_attention_heads=2,
        num_key_value_heads=1,
        head_dim=16,
        hidden_act="gelu_pytorch_tanh",
        hidden_activation="gelu_pytorch_tanh",
        rms_norm_eps=1e-6,
        max_position_embeddings=128,
    )
    vision = dict(
        hidden_size=32,
        intermediate_size=48,
        num_hidden_layers=2,
        num_attention_heads=4,
        patch_size=14,
        image_size=28,
        hidden_act="gelu_pytorch_tanh",
        layer_norm_eps=1e-6,
        vision_use_head=False,
    )
    config = PaliGemmaConfig(
        vision_config=vision,
        text_config=text,
        image_token_index=image_token,
        vocab_size=vocab,
        projection_dim=32,
        hidden_size=32,
        attn_implementation="eager",
    )
    torch.manual_seed(seed)
    model = PaliGemmaForConditionalGeneration(config).eval()
    randomize_(model, seed)
    n_img = config.text_config.num_image_tokens  # (28 / 14)^2 = 4
    assert n_img == 4
    gen = torch.Generator().manual_seed(seed + 1)
    batch, n_prefix_text, n_suffix = 2, 4, 3
    pixel_values = torch.rand((batch, 3, 28, 28), generator=gen) * 2 - 1
    text_ids = torch.randint(3, vocab - 1, (batch, n_prefix_text + n_suffix), generator=gen, dtype=torch.int64)
    text_ids[:, 0] = 2  # BOS after the image tokens, as the PaliGemma processor lays it out
    input_ids = torch.cat([torch.full((batch, n_img), image_token, dtype=torch.int64), text_ids], dim=1)
    seq = input_ids.shape[1]
    attention_mask = torch.ones((batch, seq), dtype=torch.int64)
    token_type_ids = torch.zeros((batch, seq), dtype=torch.int64)
    token_type_ids[:, n_img + n_prefix_text:] = 1  # suffix
    # HF PaliGemma's default positions are 1-indexed (cache_position + 1); stored and passed explicitly.
    position_ids = (torch.arange(seq, dtype=torch.int64) + 1).unsqueeze(0).expand(batch, -1).contiguous()
    with torch.no_grad():
        out_default = model(pixel_values=pixel_values, input_ids=input_ids, attention_mask=attention_mask,
                            token_type_ids=token_type_ids, use_cache=False)
        out = model(pixel_values=pixel_values, input_ids=input_ids, attention_mask=attention_mask,
                    token_type_ids=token_type_ids, position_ids=position_ids, use_cache=False)
    assert torch.equal(out.logits, out_default.logits), "explicit positions differ from HF defaults"
    inputs = {
        "pixel_values": pixel_values,
        "input_ids": input_ids,
        "attention_mask": attention_mask,
        "token_type_ids": token_type_ids,
        "position_ids": position_ids,
    }
    description = (
        "PaliGemmaForConditionalGeneration end to end: SigLIP (hidden 32, 2 layers, patch 14, 28x28 -> 4 "
        "tokens, post_layernorm, no head) -> multi_modal_projector Linear(32 -> 32, bias) -> divided by "
        "sqrt(32) -> written over the 4 image-token embeddings (input_ids == image_token_index 127 at the "
        "start) -> Gemma (hidden 32, 2 heads / 1 KV head, head_dim 16, MLP 48, 2 layers, vocab 128) which "
        "multiplies ALL input embeddings (image and text) by sqrt(32) -> final norm -> tied lm_head. "
        "Sequence: 4 image tokens, BOS + 3 prompt tokens (token_type_ids 0 = prefix), 3 suffix tokens "
        "(token_type_ids 1). Mask: prefix tokens attend bidirectionally to the whole prefix, suffix tokens "
        "causally (prefix + earlier suffix). Positions are 1-indexed (HF default, input.position_ids = "
        "1..S, checked equal to passing none). attention_mask is all ones (no padding)."
    )
    return save_case("paligemma_tiny", "paligemma", model, inputs, {"logits": out.logits}, description)


MODEL_CLASSES = {
    "gemma": (GemmaConfig, GemmaForCausalLM, ["input_ids", "position_ids", "attention_mask"], "logits"),
    "siglip": (SiglipVisionConfig, SiglipVisionModel, ["pixel_values"], "last_hidden_state"),
    "dinov2": (Dinov2WithRegistersConfig, Dinov2WithRegistersModel, ["pixel_values"], "last_hidden_state"),
    "paligemma": (PaliGemmaConfig, PaliGemmaForConditionalGeneration,
                  ["pixel_values", "input_ids", "attention_mask", "token_type_ids", "position_ids"], "logits"),
}


def verify(path: Path) -> None:
    """Rebuild the model from the file alone (config JSON + param.*) and rerun it on input.*."""
    import json

    from safetensors.torch import load_file
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
    tensors = load_file(str(path))
    config_cls, model_cls, input_names, output_name = MODEL_CLASSES[meta["kind"]]
    config = config_cls.from_dict(json.loads(meta["config"]))
    config._attn_implementation = "eager"
    for sub in ("text_config", "vision_config"):
        if hasattr(config, sub):
            getattr(config, sub)._attn_implementation = "eager"
    params = {k[len("param."):]: v for k, v in tensors.items() if k.startswith("param.")}
    if meta.get("keys") == "save_pretrained":
        model = from_saved(model_cls, config, params)
    else:
        model = model_cls(config).eval()
        expected_keys = set(model.state_dict())
        assert set(params) == expected_keys, (set(params) ^ expected_keys)
        model.load_state_dict(params, strict=True)
    inputs = {n: tensors[f"input.{n}"] for n in input_names if f"input.{n}" in tensors}
    with torch.no_grad():
        out = getattr(model(**inputs, **({"use_cache": False} if meta["kind"] in ("gemma", "paligemma") else {})),
                      output_name)
    assert torch.equal(out, tensors[f"output.{output_name}"]), f"{path.name}: rerun differs"


def from_saved(model_cls, config, params: dict):
    """The model `from_pretrained` builds from `params` saved as a checkpoint, insisting that no key
    is missing or unexpected."""
    from safetensors.torch import save_file

    with tempfile.TemporaryDirectory() as tmp:
        config.save_pretrained(tmp)
        save_file(params, str(Path(tmp) / "model.safetensors"), metadata={"format": "pt"})
        model, info = model_cls.from_pretrained(tmp, output_loading_info=True, attn_implementation="eager")
    problems = {k: v for k, v in info.items() if v}
    assert not problems, problems
    return model.eval()


def parse_args() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--out-dir", type=Path, default=OPTIONS.out_dir,
                        help="where the files go (default: tests/fixtures/parity)")
    parser.add_argument("--only", type=lambda s: set(s.split(",")),
                        help="comma-separated case names to write (default: every case)")
    parser.add_argument("--saved-keys", action="store_true",
                        help="also write <case>_saved, its params under the names save_pretrained writes, "
                             "where those differ from state_dict()'s")
    parser.parse_args(namespace=OPTIONS)
    OPTIONS.out_dir = OPTIONS.out_dir.resolve()


def main() -> None:
    parse_args()
    torch.set_num_threads(1)  # bit-reproducible reductions
    torch.use_deterministic_algorithms(True)
    OPTIONS.out_dir.mkdir(parents=True, exist_ok=True)
    paths = gemma_cases() + siglip_cases() + dinov2_cases() + paligemma_cases()
    print()
    total = 0
    for path in paths:
        verify(path)
        path.chmod(0o644)
        print(describe_file(path, show_keys=4))
        total += path.stat().st_size
    print(f"{len(paths)} files, {total} bytes in {OPTIONS.out_dir.relative_to(REPO_ROOT)}; each reloaded from "
          f"its own config + params and rerun: outputs identical")
    assert total < 2_000_000 and all(p.stat().st_size < 300_000 for p in paths)


if __name__ == "__main__":
    main()
