"""π0.5 reference outputs from openpi's own JAX model, for `tests/fixtures/openpi/` (issue 18.1).

What it writes (all small; the Rust test `crates/stpi-cli/tests/openpi_parity.rs` needs no Python):
  openpi_pytorch/model.safetensors  the weights under the names openpi's JAX->PyTorch converter
                                    (`examples/convert_jax_model_to_pytorch.py`) gives them, BF16 (the
                                    converter's default precision), tied embedding kept as
                                    `paligemma.lm_head.weight` only, as `safetensors.torch.save_model` does
  lerobot_pi05/model.safetensors    the same weights as LeRobot's PI05Policy saves them (`model.` prefix)
  stpi_model.json                   our Pi05Config for these sizes
  reference.safetensors             inputs and openpi's outputs, F32 (ints as I64):
      images [cams, b, h, w, 3] (0..255), image_masks [cams, b], tokens / token_mask [b, L]
      (a) velocity:  x_t [b, ah, ad], time [b], velocity [b, ah, ad]  (openpi's convention: t=1 noise,
          v ≈ noise − actions; one joint prefix+suffix forward as in `Pi0.compute_loss`)
          velocity_t1 [b, ah, ad]: the velocity at t = 1 through `sample_actions`' KV-cache path
          (x_t = sample_noise), read off `sample_actions(num_steps=1)` as noise − x_0
      (b) sample_noise [b, ah, ad], sample_actions [b, ah, ad] (`sample_actions`, num_steps=SAMPLE_STEPS)
      embedding_time [n], time_embedding [n, expert width]: openpi's `posemb_sincos` (periods 4e-3..4)
      (c) loss_actions [b, ah, ad], loss_noise, loss_time [b] (the values `compute_loss` draws from its
          rng, re-drawn here with the same calls), loss [b, ah] (`compute_loss`: mean over the action
          dimension only, padded dimensions included)

The model: `Pi0Config(pi05=True)` with openpi's "dummy" Gemma variant for both the VLM and the action
expert (width 64, 8 heads, 1 kv head, head_dim 16, mlp 128), float32. Four things are shrunk by
patching module attributes before the model is built (nothing else), to keep the fixture near 1 MB:
  - `gemma.get_config("dummy")`'s depth 4 -> DEPTH (still a scanned stack of layers);
  - `gemma.PALIGEMMA_VOCAB_SIZE` 257152 -> VOCAB (the embedding alone would be 66 MB);
  - `siglip.Module`'s variant: `Pi0` asks for "So400m/14" (400M parameters); here a SigLIP with the
    same code path and patch 14 but width 32, depth 2, mlp 64, 4 heads;
  - `model.IMAGE_RESOLUTION` and `preprocess_observation`'s default 224x224 -> IMAGE x IMAGE
    (otherwise every image is resized to 224).
Every parameter is then perturbed with N(0, 0.1²) noise from a fixed seed (openpi initialises the adaRMS
modulation and the SigLIP head to zero, which would hide the adaRMS gate, shift and scale entirely)
and rounded to bf16 so that the BF16 files hold exactly the weights the reference ran with.

Key mapping: re-implemented from openpi's `examples/convert_jax_model_to_pytorch.py`
(`slice_paligemma_state_dict`, `slice_gemma_state_dict`, the projection loop of
`convert_pi0_checkpoint`), openpi commit 15a9616a00943ada6c20a0f158e3adb39df2ccac. One deliberate
difference: the converter builds the VLM's `o_proj.weight` as `attn_vec_einsum[i].transpose(2, 0, 1)
.reshape(heads*head_dim, width)`, which is only right because heads*head_dim == width in gemma_2b; here
(dummy: 8*16 = 128 != 64) it is reshaped to [width, heads*head_dim], as the converter already does for
the expert.

torch: openpi's `model.py`, `array_typing.py` and `image_tools.py` import torch (and
`openpi.models_pytorch`) only for type unions and the PyTorch port; the JAX model never calls it, so
tiny stand-in modules are registered instead of installing torch.

How to run (Python 3.11, CPU only; about a minute):
  python3.11 -m venv /work/venvs/openpi
  /work/venvs/openpi/bin/pip install jax==0.5.3 jaxlib==0.5.3 flax==0.10.2 jaxtyping==0.2.36 \
      beartype==0.19.0 ml-dtypes==0.4.1 tensorstore==0.1.74 orbax-checkpoint==0.11.13 \
      "numpy>=1.22.4,<2.0.0" einops augmax typing-extensions safetensors
  (pins as openpi's pyproject.toml; jax without the [cuda12] extra)
  openpi source: `git archive 15a9616a00943ada6c20a0f158e3adb39df2ccac src` of
  Physical-Intelligence/openpi, extracted to OPENPI_SRC (default /work/venvs/openpi-src)
  /work/venvs/openpi/bin/python scripts/make_openpi_fixtures.py [--openpi-src DIR]
"""

import argparse
import dataclasses
import json
import sys
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "tests/fixtures/openpi"

SEED = 1801
VOCAB = 128
IMAGE = 28
DEPTH = 2
VISION = dict(width=32, depth=2, mlp_dim=64, num_heads=4, patch_size=(14, 14))
BATCH = 2
HORIZON = 5
ACTION_DIM = 32
MAX_TOKEN_LEN = 12
SAMPLE_STEPS = 3
PERTURB_STD = 0.1


def stub_torch() -> None:
    """Registers stand-ins for the torch names openpi's JAX modules import."""
    torch = types.ModuleType("torch")
    torch.Tensor = type("Tensor", (), {})
    torch.uint8 = "torch.uint8"
    torch.float32 = "torch.float32"
    nn = types.ModuleType("torch.nn")
    functional = types.ModuleType("torch.nn.functional")
    torch.nn = nn
    nn.functional = functional
    pytorch_port = types.ModuleType("openpi.models_pytorch")
    pytorch_port.pi0_pytorch = types.ModuleType("openpi.models_pytorch.pi0_pytorch")
    sys.modules.update({
        "torch": torch,
        "torch.nn": nn,
        "torch.nn.functional": functional,
        "openpi.models_pytorch": pytorch_port,
        "openpi.models_pytorch.pi0_pytorch": pytorch_port.pi0_pytorch,
    })


def import_openpi(src: Path):
    sys.path.insert(0, str(src / "src"))
    stub_torch()
    import openpi.models.gemma as gemma
    import openpi.models.model as model
    import openpi.models.siglip as siglip

    gemma.PALIGEMMA_VOCAB_SIZE = VOCAB
    get_config = gemma.get_config
    gemma.get_config = lambda variant: dataclasses.replace(get_config(variant), depth=DEPTH)
    model.IMAGE_RESOLUTION = (IMAGE, IMAGE)
    model.preprocess_observation.__kwdefaults__["image_resolution"] = (IMAGE, IMAGE)
    original = siglip.Module

    def tiny_siglip(num_classes=None, *, variant=None, **kw):
        assert variant == "So400m/14", variant
        return original(num_classes, **{**VISION, **kw})

    siglip.Module = tiny_siglip
    import openpi.models.pi0 as pi0
    import openpi.models.pi0_config as pi0_config

    return pi0, pi0_config, model, gemma


# --------------------------------------------------------------------------- weights


def perturbed_model(pi0_config, seed: int):
    import jax
    import jax.numpy as jnp
    from flax import nnx
    import ml_dtypes

    config = pi0_config.Pi0Config(
        pi05=True,
        paligemma_variant="dummy",
        action_expert_variant="dummy",
        dtype="float32",
        action_dim=ACTION_DIM,
        action_horizon=HORIZON,
        max_token_len=MAX_TOKEN_LEN,
        pytorch_compile_mode=None,
    )
    net = config.create(jax.random.key(seed))
    graphdef, state = nnx.split(net)
    rng = np.random.default_rng(seed)

    def perturb(x):
        x = np.asarray(x, np.float32)
        if not np.issubdtype(x.dtype, np.floating):
            return x
        y = x + rng.normal(0.0, PERTURB_STD, x.shape).astype(np.float32)
        return jnp.asarray(y.astype(ml_dtypes.bfloat16).astype(np.float32))

    params = nnx.state(net, nnx.Param)
    params = jax.tree.map(perturb, params)
    nnx.update(net, params)
    from flax import traverse_util

    flat = {k: np.asarray(v) for k, v in traverse_util.flatten_dict(params.to_pure_dict(), sep="/").items()}
    return config, net, flat


def linear_t(kernel):
    """flax Dense kernel [in, out] -> torch Linear weight [out, in]."""
    return kernel.T


def vision_keys(p: dict, depth: int) -> dict:
    """`slice_paligemma_state_dict`, SigLIP part (the converter's names, per scanned layer)."""
    pre = "paligemma_with_expert.paligemma.model.vision_tower.vision_model."
    img = "PaliGemma/img/"
    width = p[img + "embedding/bias"].shape[0]
    out = {
        pre + "embeddings.patch_embedding.weight": p[img + "embedding/kernel"].transpose(3, 2, 0, 1),
        pre + "embeddings.patch_embedding.bias": p[img + "embedding/bias"],
        pre + "embeddings.position_embedding.weight": p[img + "pos_embedding"].reshape(-1, width),
        pre + "post_layernorm.weight": p[img + "Transformer/encoder_norm/scale"],
        pre + "post_layernorm.bias": p[img + "Transformer/encoder_norm/bias"],
    }
    block = img + "Transformer/encoderblock/"
    attn = block + "MultiHeadDotProductAttention_0/"
    for i in range(depth):
        lp = f"{pre}encoder.layers.{i}."
        for ours, theirs in (("layer_norm1", "LayerNorm_0"), ("layer_norm2", "LayerNorm_1")):
            out[lp + ours + ".weight"] = p[block + theirs + "/scale"][i]
            out[lp + ours + ".bias"] = p[block + theirs + "/bias"][i]
        for ours, theirs in (("fc1", "Dense_0"), ("fc2", "Dense_1")):
            out[lp + f"mlp.{ours}.weight"] = linear_t(p[block + f"MlpBlock_0/{theirs}/kernel"][i])
            out[lp + f"mlp.{ours}.bias"] = p[block + f"MlpBlock_0/{theirs}/bias"][i]
        for ours, theirs in (("q_proj", "query"), ("k_proj", "key"), ("v_proj", "value")):
            # kernel [width, heads, head_dim] -> [heads*head_dim, width]
            out[lp + f"self_attn.{ours}.weight"] = p[attn + theirs + "/kernel"][i].reshape(width, -1).T
            out[lp + f"self_attn.{ours}.bias"] = p[attn + theirs + "/bias"][i].reshape(-1)
        # out kernel [heads, head_dim, width] -> [width, heads*head_dim]
        out[lp + "self_attn.out_proj.weight"] = p[attn + "out/kernel"][i].reshape(-1, width).T
        out[lp + "self_attn.out_proj.bias"] = p[attn + "out/bias"][i]
    return out


def gemma_layer_keys(p: dict, pre: str, suffix: str, depth: int, adaptive: bool) -> dict:
    """`slice_paligemma_state_dict` (suffix "") / `slice_gemma_state_dict` (suffix "_1"), one decoder."""
    llm = "PaliGemma/llm/layers/"
    q = p[f"{llm}attn/q_einsum{suffix}/w"]  # [L, heads, width, head_dim]
    kv = p[f"{llm}attn/kv_einsum{suffix}/w"]  # [L, 2, kv_heads, width, head_dim]
    o = p[f"{llm}attn/attn_vec_einsum{suffix}/w"]  # [L, heads, head_dim, width]
    gating = p[f"{llm}mlp{suffix}/gating_einsum"]  # [L, 2, width, mlp]
    down = p[f"{llm}mlp{suffix}/linear"]  # [L, mlp, width]
    out = {}
    for i in range(depth):
        heads, width, head_dim = q[i].shape
        lp = f"{pre}layers.{i}."
        out[lp + "self_attn.q_proj.weight"] = q[i].transpose(0, 2, 1).reshape(heads * head_dim, width)
        out[lp + "self_attn.k_proj.weight"] = kv[i, 0, 0].T
        out[lp + "self_attn.v_proj.weight"] = kv[i, 1, 0].T
        out[lp + "self_attn.o_proj.weight"] = o[i].reshape(heads * head_dim, width).T
        out[lp + "mlp.gate_proj.weight"] = gating[i, 0].T
        out[lp + "mlp.up_proj.weight"] = gating[i, 1].T
        out[lp + "mlp.down_proj.weight"] = down[i].T
        for ours, theirs in (("input_layernorm", "pre_attention_norm"), ("post_attention_layernorm", "pre_ffw_norm")):
            if adaptive:
                out[lp + ours + ".dense.weight"] = linear_t(p[f"{llm}{theirs}{suffix}/Dense_0/kernel"][i])
                out[lp + ours + ".dense.bias"] = p[f"{llm}{theirs}{suffix}/Dense_0/bias"][i]
            else:
                out[lp + ours + ".weight"] = p[f"{llm}{theirs}{suffix}/scale"][i]
    final = f"PaliGemma/llm/final_norm{suffix}/"
    if adaptive:
        out[pre + "norm.dense.weight"] = linear_t(p[final + "Dense_0/kernel"])
        out[pre + "norm.dense.bias"] = p[final + "Dense_0/bias"]
    else:
        out[pre + "norm.weight"] = p[final + "scale"]
    return out


def openpi_pytorch_state(p: dict, depth: int, rng) -> dict:
    """The state dict as openpi's converter saves it (`save_model` keeps only `lm_head` of the tied pair)."""
    pg = "paligemma_with_expert.paligemma."
    out = vision_keys(p, VISION["depth"])
    out[pg + "model.multi_modal_projector.linear.weight"] = linear_t(p["PaliGemma/img/head/kernel"])
    out[pg + "model.multi_modal_projector.linear.bias"] = p["PaliGemma/img/head/bias"]
    out[pg + "lm_head.weight"] = p["PaliGemma/llm/embedder/input_embedding"]
    out |= gemma_layer_keys(p, pg + "model.language_model.", "", depth, adaptive=False)
    out |= gemma_layer_keys(p, "paligemma_with_expert.gemma_expert.model.", "_1", depth, adaptive=True)
    # PI0Pytorch's expert keeps a randomly initialised, never used LM head; the converter saves it.
    expert_width = p["action_in_proj/bias"].shape[0]
    out["paligemma_with_expert.gemma_expert.lm_head.weight"] = (
        rng.normal(0, 0.02, (VOCAB, expert_width)).astype(np.float32))
    for name in ("action_in_proj", "action_out_proj", "time_mlp_in", "time_mlp_out"):
        out[f"{name}.weight"] = linear_t(p[f"{name}/kernel"])
        out[f"{name}.bias"] = p[f"{name}/bias"]
    return {k: np.ascontiguousarray(v) for k, v in out.items()}


def save_bf16(state: dict, path: Path) -> None:
    import ml_dtypes
    from safetensors.numpy import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.astype(ml_dtypes.bfloat16) for k, v in state.items()}, str(path), metadata={"format": "pt"})


def stpi_model_json(depth: int) -> dict:
    dummy = dict(width=64, depth=depth, mlp_width=128, heads=8, kv_heads=1, head_dim=16)
    return {
        "paligemma": {
            "vision": {"width": VISION["width"], "depth": VISION["depth"], "mlp_width": VISION["mlp_dim"],
                       "heads": VISION["num_heads"], "patch_size": VISION["patch_size"][0], "image_size": IMAGE},
            "llm": {**dummy, "vocab_size": VOCAB, "adarms_cond_width": None},
            "image_token_id": VOCAB - 1,
        },
        "expert": {**dummy, "vocab_size": None, "adarms_cond_width": dummy["width"]},
        "action_dim": ACTION_DIM,
    }


# --------------------------------------------------------------------------- reference


def inputs(rng):
    cams = 3
    images = rng.integers(0, 256, (cams, BATCH, IMAGE, IMAGE, 3)).astype(np.uint8)
    # The right wrist camera is missing for sample 0 (a single-arm robot), as openpi masks it.
    image_masks = np.ones((cams, BATCH), bool)
    image_masks[2, 0] = False
    lengths = [9, 5]  # prompt tokens, then padding up to max_token_len
    tokens = np.zeros((BATCH, MAX_TOKEN_LEN), np.int32)
    token_mask = np.zeros((BATCH, MAX_TOKEN_LEN), bool)
    for b, n in enumerate(lengths):
        tokens[b, :n] = rng.integers(1, VOCAB, n)
        token_mask[b, :n] = True
    return images, image_masks, tokens, token_mask


def observation(model_mod, images, image_masks, tokens, token_mask):
    keys = model_mod.IMAGE_KEYS
    data = {
        "image": {k: images[i] for i, k in enumerate(keys)},  # uint8: from_dict maps to [-1, 1]
        "image_mask": {k: image_masks[i] for i, k in enumerate(keys)},
        "state": np.zeros((BATCH, ACTION_DIM), np.float32),
        "tokenized_prompt": tokens,
        "tokenized_prompt_mask": token_mask,
    }
    import jax
    import jax.numpy as jnp

    return jax.tree.map(jnp.asarray, model_mod.Observation.from_dict(data))


def joint_velocity(pi0, model_mod, net, obs, x_t, time):
    """`Pi0.compute_loss`'s forward (one pass over prefix + suffix) for given x_t and t."""
    import jax.numpy as jnp

    obs = model_mod.preprocess_observation(None, obs, train=False)
    prefix_tokens, prefix_mask, prefix_ar = net.embed_prefix(obs)
    suffix_tokens, suffix_mask, suffix_ar, adarms_cond = net.embed_suffix(obs, x_t, time)
    input_mask = jnp.concatenate([prefix_mask, suffix_mask], axis=1)
    ar_mask = jnp.concatenate([prefix_ar, suffix_ar], axis=0)
    attn_mask = pi0.make_attn_mask(input_mask, ar_mask)
    positions = jnp.cumsum(input_mask, axis=1) - 1
    (_, suffix_out), _ = net.PaliGemma.llm(
        [prefix_tokens, suffix_tokens], mask=attn_mask, positions=positions, adarms_cond=[None, adarms_cond])
    return net.action_out_proj(suffix_out[:, -HORIZON:])


def reference(pi0, model_mod, net, rng) -> dict:
    import jax
    import jax.numpy as jnp

    images, image_masks, tokens, token_mask = inputs(rng)
    obs = observation(model_mod, images, image_masks, tokens, token_mask)
    shape = (BATCH, HORIZON, ACTION_DIM)
    normal = lambda: rng.normal(0, 1, shape).astype(np.float32)  # noqa: E731
    out = {
        "images": images.astype(np.float32),
        "image_masks": image_masks.astype(np.int64),
        "tokens": tokens.astype(np.int64),
        "token_mask": token_mask.astype(np.int64),
    }
    embedding_time = np.array([1.0, 0.37, 0.81, 0.001, 0.5], np.float32)
    width = net.action_in_proj.out_features
    out |= {"embedding_time": embedding_time, "time_embedding": np.asarray(
        pi0.posemb_sincos(jnp.asarray(embedding_time), width, min_period=4e-3, max_period=4.0))}
    # (a) one velocity at a general time, through the joint forward
    x_t, time = normal(), np.array([0.37, 0.81], np.float32)
    out |= {"x_t": x_t, "time": time,
            "velocity": np.asarray(joint_velocity(pi0, model_mod, net, obs, jnp.asarray(x_t), jnp.asarray(time)))}
    # (b) sample_actions; its one-step form gives the KV-cache velocity at t = 1
    noise = normal()
    one = net.sample_actions(jax.random.key(0), obs, num_steps=1, noise=jnp.asarray(noise))
    out |= {"sample_noise": noise, "velocity_t1": noise - np.asarray(one),
            "sample_actions": np.asarray(
                net.sample_actions(jax.random.key(0), obs, num_steps=SAMPLE_STEPS, noise=jnp.asarray(noise)))}
    # (c) compute_loss, with the noise and time it draws re-drawn by the same calls
    actions = normal()
    loss_rng = jax.random.key(SEED + 1)
    loss = net.compute_loss(loss_rng, obs, jnp.asarray(actions), train=False)
    _, noise_rng, time_rng = jax.random.split(loss_rng, 3)
    loss_noise = jax.random.normal(noise_rng, shape)
    loss_time = jax.random.beta(time_rng, 1.5, 1, (BATCH,)) * 0.999 + 0.001
    t = loss_time[:, None, None]
    check = joint_velocity(pi0, model_mod, net, obs, t * loss_noise + (1 - t) * actions, loss_time)
    recomputed = jnp.mean(jnp.square(check - (loss_noise - actions)), axis=-1)
    assert np.allclose(recomputed, loss, atol=1e-6), "compute_loss did not draw the re-drawn noise/time"
    out |= {"loss_actions": actions, "loss_noise": np.asarray(loss_noise, np.float32),
            "loss_time": np.asarray(loss_time, np.float32), "loss": np.asarray(loss, np.float32)}
    return {k: np.ascontiguousarray(v) for k, v in out.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--openpi-src", type=Path, default=Path("/work/venvs/openpi-src"))
    args = parser.parse_args()
    import jax

    jax.config.update("jax_default_matmul_precision", "highest")
    pi0, pi0_config, model_mod, gemma = import_openpi(args.openpi_src)
    config, net, flat = perturbed_model(pi0_config, SEED)
    depth = gemma.get_config(config.paligemma_variant).depth
    rng = np.random.default_rng(SEED)
    state = openpi_pytorch_state(flat, depth, rng)
    save_bf16(state, OUT / "openpi_pytorch/model.safetensors")
    save_bf16({"model." + k: v for k, v in state.items()}, OUT / "lerobot_pi05/model.safetensors")
    (OUT / "stpi_model.json").write_text(json.dumps(stpi_model_json(depth), indent=2) + "\n")
    from safetensors.numpy import save_file

    ref = reference(pi0, model_mod, net, rng)
    save_file(ref, str(OUT / "reference.safetensors"))
    for k, v in ref.items():
        print(f"{k:16} {v.shape} {v.dtype} |max| {np.abs(v).max():.4g}")
    print(f"{len(state)} weight tensors, {sum(v.size for v in state.values())} parameters")


if __name__ == "__main__":
    main()
