"""PyTorch reference timing on CPU: forward + backward of a Gemma decoder stack, or (with --stpi)
one full ST-π training step at the smoke or mid-size config of `stpi-bench step`.

Builds `transformers.GemmaModel` from a config given on the command line (random init, float32),
feeds random `inputs_embeds` [batch, seq, width] directly (so the embedding table does not dominate;
note GemmaModel still multiplies them by sqrt(width)), and times one training step:
    loss = mean(last_hidden_state ** 2); loss.backward()
with `torch.set_num_threads(--threads)`. Prints ONE JSON line:
    {"impl": "pytorch", "torch": ..., "transformers": ..., "threads": N, "attn": "eager"|"sdpa",
     "config": {...}, "params": ..., "step_ms_median": ..., "step_ms_min": ..., "tokens_per_s": ...,
     "model_gflop_per_step": ..., "achieved_gflops": ..., "matmul_gflops": ..., "peak_rss_mb": ...}
`matmul_gflops` is torch's own 1024x1024x1024 f32 matmul rate at the same thread count (best of 5),
so `achieved_gflops / matmul_gflops` is the fraction of attainable peak. `model_gflop_per_step` counts
matmul FLOPs only: forward = 2*tokens*(linear weights) + 4*batch*heads*seq^2*head_dim (QK^T and PV,
full square, no causal saving), backward = 2 x forward. `peak_rss_mb` is the process's max RSS
(resource.getrusage), which includes the Python/torch runtime. `loadavg_1m` is reported so a timing
taken on a busy machine can be recognised.

With `--stpi tiny|mid` the same script instead times the equivalent of `stpi-bench step --preset
tiny|mid`: HF `SiglipVisionModel` and `Dinov2WithRegistersModel` on the W·V images, the geometry
adapter, time encoder and fusion, history pooling, HF `GemmaModel` over the VLM sequence (f_4D,
instruction, prompt blocks, captions) keeping its per-layer keys/values, tied-embedding caption
logits with cross-entropy, the regression heads, then the adaRMS action expert (no HF module
exists; written below from the same equations as `gemma.rs`/`mixture.rs`) run once per generator
over the cached prefix keys/values, the velocity fusion and the flow loss; backward,
`clip_grad_norm_(1.0)` and `torch.optim.AdamW`. The VLM runs under HF's causal mask rather than
SPEC §3.5's block mask: eager attention computes every score either way, so the cost is the
same. Prints ONE JSON line with `samples_per_s`, `tokens_per_s` (VLM sequence tokens), the
forward/backward/optimizer split and `base_rss_mb` (RSS before the model was built).

Pinned versions: scripts/requirements-parity.txt (torch 2.9.1, transformers 5.0.0).
Run, e.g.:
    /work/venvs/parity/bin/python scripts/bench_reference.py --width 512 --depth 4 --heads 8 \\
        --kv-heads 1 --head-dim 64 --mlp 2048 --seq 256 --batch 2 --threads 2 --warmup 2 --iters 10
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import time


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Time forward+backward of an HF GemmaModel stack on CPU.")
    p.add_argument("--width", type=int, default=256, help="hidden size")
    p.add_argument("--depth", type=int, default=4, help="number of decoder layers")
    p.add_argument("--heads", type=int, default=4, help="query heads")
    p.add_argument("--kv-heads", type=int, default=1, help="key/value heads")
    p.add_argument("--head-dim", type=int, default=64)
    p.add_argument("--mlp", type=int, default=1024, help="MLP (intermediate) width")
    p.add_argument("--vocab", type=int, default=256, help="vocabulary (unused by the timed step)")
    p.add_argument("--seq", type=int, default=128)
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--iters", type=int, default=10)
    p.add_argument("--attn", choices=["eager", "sdpa"], default="eager", help="HF attention implementation")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stpi", choices=sorted(STPI_PRESETS), help="time a full ST-π training step instead")
    p.add_argument("--infer", action="store_true",
                   help="with --stpi: time action sampling (plan + T Euler steps) instead of the step")
    p.add_argument("--steps", type=int, default=10, help="with --infer: T, Euler steps per chunk")
    p.add_argument("--compile", action="store_true", help="with --infer: also time it under torch.compile")
    p.add_argument("--compile-budget-s", type=int, default=300,
                   help="with --compile: give up compiling (and report why) after this many seconds")
    return p.parse_args()


# The presets of `stpi-bench step` (StPiConfig::tiny and bench.rs `mid_size`).
STPI_PRESETS = {
    "tiny": dict(
        llm=dict(width=64, depth=2, mlp=128, heads=4, kv_heads=1, head_dim=16, vocab=512),
        expert=dict(width=32, mlp=64),
        vision=dict(width=32, depth=2, mlp=64, heads=4, patch=14, image=56),
        geometry=dict(width=32, depth=2, mlp=64, heads=4, registers=4),
        time=dict(fourier=16, width=16),
        action_dim=8,
        shape=dict(frames=2, views=1, prompts=2, semantic=2, horizon=4, instruction=6, caption=4, pool=2),
    ),
    "mid": dict(
        llm=dict(width=768, depth=6, mlp=3072, heads=8, kv_heads=1, head_dim=64, vocab=8192),
        expert=dict(width=384, mlp=1536),
        vision=dict(width=384, depth=4, mlp=1536, heads=6, patch=14, image=112),
        geometry=dict(width=384, depth=4, mlp=1536, heads=6, registers=4),
        time=dict(fourier=128, width=128),
        action_dim=32,
        shape=dict(frames=4, views=2, prompts=3, semantic=4, horizon=16, instruction=48, caption=16, pool=2),
    ),
}


def build_stpi(args: argparse.Namespace):
    """The ST-π network of `stpi-bench step|infer --preset` in PyTorch (see the module docstring),
    seeded with `args.seed`, and a synthetic batch of `args.batch` samples."""
    from types import SimpleNamespace

    import torch
    import torch.nn.functional as F
    from torch import nn
    from transformers import (
        Dinov2WithRegistersConfig,
        Dinov2WithRegistersModel,
        GemmaConfig,
        GemmaModel,
        SiglipVisionConfig,
        SiglipVisionModel,
    )
    from transformers.models.gemma.modeling_gemma import apply_rotary_pos_emb

    cfg = STPI_PRESETS[args.stpi]
    L, E, Vc, G, T, S = cfg["llm"], cfg["expert"], cfg["vision"], cfg["geometry"], cfg["time"], cfg["shape"]
    D, De, A = L["width"], E["width"], cfg["action_dim"]
    B, W, V, K, M, H = args.batch, S["frames"], S["views"], S["prompts"], S["semantic"], S["horizon"]
    grid = Vc["image"] // Vc["patch"]
    pooled = (grid // S["pool"]) ** 2
    obs_tokens = V * (grid * grid + (W - 1) * pooled)
    seq = obs_tokens + S["instruction"] + K * (M + 2 + S["caption"])
    prompts_at = obs_tokens + S["instruction"]
    block = M + 2

    class AdaRms(nn.Module):
        """x / rms(x) · (1 + scale) + shift, gate returned (π0.5 adaRMS)."""

        def __init__(self, width: int):
            super().__init__()
            self.dense = nn.Linear(width, 3 * width)

        def forward(self, x, cond):
            scale, shift, gate = self.dense(cond)[:, None, :].chunk(3, dim=-1)
            normed = x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + 1e-6)
            return normed * (1 + scale) + shift, gate

    class ExpertLayer(nn.Module):
        def __init__(self):
            super().__init__()
            hd, nh, nkv = L["head_dim"], L["heads"], L["kv_heads"]
            self.norm1, self.norm2 = AdaRms(De), AdaRms(De)
            self.q = nn.Linear(De, nh * hd, bias=False)
            self.k = nn.Linear(De, nkv * hd, bias=False)
            self.v = nn.Linear(De, nkv * hd, bias=False)
            self.o = nn.Linear(nh * hd, De, bias=False)
            self.gate = nn.Linear(De, E["mlp"], bias=False)
            self.up = nn.Linear(De, E["mlp"], bias=False)
            self.down = nn.Linear(E["mlp"], De, bias=False)

        def forward(self, x, cond, cos, sin, past_k, past_v, bias=None):
            """bias: None (every key visible) or additive [b, 1, s, past + s]."""
            b, s, _ = x.shape
            hd, nh, nkv = L["head_dim"], L["heads"], L["kv_heads"]
            y, g = self.norm1(x, cond)
            q = self.q(y).view(b, s, nh, hd).transpose(1, 2)
            k = self.k(y).view(b, s, nkv, hd).transpose(1, 2)
            v = self.v(y).view(b, s, nkv, hd).transpose(1, 2)
            q, k = apply_rotary_pos_emb(q, k, cos, sin)
            k = torch.cat([past_k, k], 2).repeat_interleave(nh // nkv, 1)
            v = torch.cat([past_v, v], 2).repeat_interleave(nh // nkv, 1)
            scores = q @ k.transpose(2, 3) / math.sqrt(hd)
            probs = (scores if bias is None else scores + bias).softmax(-1)
            x = x + self.o((probs @ v).transpose(1, 2).reshape(b, s, nh * hd)) * g
            y, g = self.norm2(x, cond)
            return x + self.down(F.gelu(self.gate(y), approximate="tanh") * self.up(y)) * g

    def head(n: int) -> nn.Module:
        return nn.Sequential(nn.LayerNorm(D), nn.Linear(D, D), nn.GELU(), nn.Linear(D, n))

    def generator_bias(spatial: bool):
        """`Generator::visibility` (dual_generator.rs) of the spatial or the temporal pass as an
        additive mask: f_4D, s_1 and x_1 (spatial) or τ_1 (temporal), then the action tokens,
        all of them (spatial) or causally (temporal). [1, 1, H, seq + H]."""
        reads = torch.zeros(seq, dtype=torch.bool)
        reads[:obs_tokens] = True
        reads[prompts_at:prompts_at + M] = True
        reads[prompts_at + M + (0 if spatial else 1)] = True
        actions = torch.ones(H, H, dtype=torch.bool)
        if not spatial:
            actions = actions.tril()
        visible = torch.cat([reads.expand(H, seq), actions], 1)
        return torch.zeros(H, seq + H).masked_fill(~visible, float("-inf"))[None, None]

    class StPiReference(nn.Module):
        def __init__(self):
            super().__init__()
            self.vision = SiglipVisionModel(SiglipVisionConfig(
                hidden_size=Vc["width"], intermediate_size=Vc["mlp"], num_hidden_layers=Vc["depth"],
                num_attention_heads=Vc["heads"], image_size=Vc["image"], patch_size=Vc["patch"],
                vision_use_head=False, attn_implementation=args.attn))
            self.vision_proj = nn.Linear(Vc["width"], D)
            self.geometry = Dinov2WithRegistersModel(Dinov2WithRegistersConfig(
                hidden_size=G["width"], num_hidden_layers=G["depth"], num_attention_heads=G["heads"],
                mlp_ratio=G["mlp"] / G["width"], patch_size=Vc["patch"], image_size=Vc["image"],
                num_register_tokens=G["registers"], attn_implementation=args.attn))
            self.adapter = nn.Sequential(nn.LayerNorm(G["width"]), nn.Linear(G["width"], D), nn.GELU(), nn.Linear(D, D))
            self.frequencies = nn.Parameter(torch.randn(T["fourier"] // 2))
            self.time_mlp = nn.Sequential(nn.Linear(T["fourier"], T["width"]), nn.GELU(), nn.Linear(T["width"], T["width"]))
            self.fusion = nn.Linear(2 * D + T["width"], D)
            self.llm = GemmaModel(GemmaConfig(
                vocab_size=L["vocab"], hidden_size=D, intermediate_size=L["mlp"], num_hidden_layers=L["depth"],
                num_attention_heads=L["heads"], num_key_value_heads=L["kv_heads"], head_dim=L["head_dim"],
                hidden_act="gelu_pytorch_tanh", max_position_embeddings=seq + H, attn_implementation=args.attn))
            self.prompts = nn.Parameter(torch.randn(K, M + 2, D))
            self.spatial, self.temporal = head(6), head(1)
            self.expert_layers = nn.ModuleList(ExpertLayer() for _ in range(L["depth"]))
            self.expert_norm = AdaRms(De)
            self.action_in, self.action_out = nn.Linear(A, De), nn.Linear(De, A)
            self.time_in, self.time_out = nn.Linear(De, De), nn.Linear(De, De)

        def encode(self, siglip, dino, times):
            images = W * V
            f_v = self.vision_proj(self.vision(pixel_values=siglip).last_hidden_state)
            f_g = self.adapter(self.geometry(pixel_values=dino).last_hidden_state[:, 1 + G["registers"]:])
            angles = times[..., None] * self.frequencies * 2 * math.pi
            phi = self.time_mlp(torch.cat([angles.cos(), angles.sin()], -1))  # [b, W, D_t]
            phi = phi[:, :, None].expand(B, W, V, T["width"]).reshape(B * images, 1, T["width"])
            f = self.fusion(torch.cat([f_v, f_g, phi.expand(-1, grid * grid, -1)], -1)).view(B, W, V, grid, grid, D)
            current = f[:, -1].reshape(B, V * grid * grid, D)
            p = S["pool"]
            history = f[:, :-1].reshape(B * (W - 1) * V, grid, grid, D).permute(0, 3, 1, 2)
            history = F.avg_pool2d(history, p).permute(0, 2, 3, 1).reshape(B, (W - 1) * V * pooled, D)
            return torch.cat([history, current], 1)

        def plan(self, batch):
            """One VLM forward over [f_4D][instruction][prompt blocks][captions]: the final-normed
            hidden states and every layer's (keys, values), [b, kv_heads, seq, head_dim] each."""
            embed = self.llm.embed_tokens
            captions = batch["captions"].view(B, K * S["caption"])
            x = torch.cat([
                self.encode(batch["siglip"], batch["dino"], batch["times"]),
                embed(batch["instruction"]) * math.sqrt(D),
                self.prompts.reshape(1, K * (M + 2), D).expand(B, -1, -1),
                embed(captions) * math.sqrt(D),
            ], 1)
            # GemmaModel scales inputs_embeds by √D itself; divide so the sequence is as built.
            out = self.llm(inputs_embeds=x / math.sqrt(D), use_cache=True)
            cache = [(layer.keys, layer.values) for layer in out.past_key_values.layers]
            return out.last_hidden_state, cache

        def velocity(self, cache, noisy, tau, masked: bool):
            """`StPi::velocity`: both generator passes of the expert over the cached prefix,
            fused with α = τ. Under `masked` each pass reads what its generator may (inference);
            without, every key (the training step's reference, whose cost is the same)."""
            half = De // 2
            period = 4e-3 * (4.0 / 4e-3) ** torch.linspace(0, 1, half)
            angle = (1 - tau)[:, None] / period * 2 * math.pi
            cond = F.silu(self.time_out(F.silu(self.time_in(torch.cat([angle.sin(), angle.cos()], -1)))))
            # Actions sit right after x_1.
            positions = torch.arange(prompts_at + M + 1, prompts_at + M + 1 + H).expand(B, H)
            cos, sin = self.llm.rotary_emb(noisy, positions)
            suffix = self.action_in(noisy)
            velocities = []
            for spatial in (True, False):
                bias = generator_bias(spatial) if masked else None
                y = suffix
                for layer, (past_k, past_v) in zip(self.expert_layers, cache):
                    y = layer(y, cond, cos, sin, past_k, past_v, bias)
                velocities.append(-self.action_out(self.expert_norm(y, cond)[0]))
            alpha = tau[:, None, None]
            return alpha * velocities[1] + (1 - alpha) * velocities[0]

        def forward(self, batch):
            """The training objective of `stpi-bench step`."""
            hidden, cache = self.plan(batch)
            embed = self.llm.embed_tokens
            captions = batch["captions"].view(B, K * S["caption"])
            semantic = [prompts_at + k * block + M - 1 for k in range(K)]
            caption_at = prompts_at + K * block
            predictors = [i for k in range(K) for i in
                          [semantic[k]] + [caption_at + k * S["caption"] + j for j in range(S["caption"] - 1)]]
            logits = hidden[:, predictors] @ embed.weight.T
            lm = F.cross_entropy(logits.reshape(-1, L["vocab"]), captions.reshape(-1))
            spatial = F.l1_loss(self.spatial(hidden[:, [prompts_at + k * block + M for k in range(K)]]), batch["spatial"])
            temporal = F.l1_loss(self.temporal(hidden[:, [prompts_at + k * block + M + 1 for k in range(K)]]).squeeze(-1), batch["temporal"])

            tau = torch.rand(B)
            noise = torch.randn(B, H, A)
            noisy = tau[:, None, None] * batch["actions"] + (1 - tau[:, None, None]) * noise
            velocity = self.velocity(cache, noisy, tau, masked=False)
            flow = F.mse_loss(velocity, batch["actions"] - noise)
            return lm + 5 * spatial + 5 * temporal + 10 * flow

    torch.manual_seed(args.seed)
    model = StPiReference()
    images, size = W * V, Vc["image"]
    ids = lambda *shape: torch.randint(2, 52, shape)
    batch = {
        "siglip": torch.rand(B * images, 3, size, size) * 2 - 1,
        "dino": torch.rand(B * images, 3, size, size) * 2 - 1,
        "times": -0.5 * torch.arange(W - 1, -1, -1, dtype=torch.float32).expand(B, W),
        "instruction": ids(B, S["instruction"]),
        "captions": ids(B, K, S["caption"]),
        "spatial": torch.randn(B, K, 6),
        "temporal": torch.rand(B, K) * 5,
        "actions": torch.randn(B, H, A),
    }
    return SimpleNamespace(model=model, batch=batch, seq=seq, horizon=H, action_dim=A)


def stpi_step(args: argparse.Namespace) -> dict:
    """Times the ST-π training step of `stpi-bench step` (see the module docstring)."""
    import torch

    base_rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    net = build_stpi(args)
    model, batch, B, seq = net.model.train(), net.batch, args.batch, net.seq
    params = sum(p.numel() for p in model.parameters())
    optim = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-2)

    def step() -> tuple[float, float, float, float]:
        t0 = time.perf_counter()
        loss = model(batch)
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optim.step()
        optim.zero_grad(set_to_none=True)
        t3 = time.perf_counter()
        return t3 - t0, t1 - t0, t2 - t1, t3 - t2

    for _ in range(args.warmup):
        step()
    times = [step() for _ in range(args.iters)]
    median = lambda i: statistics.median(t[i] for t in times)
    # FLOPs of forward + backward (matmuls, convolutions, attention) as torch counts them, once,
    # outside the timed steps.
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        model(batch).backward()
    optim.zero_grad(set_to_none=True)
    gflop = counter.get_total_flops() / 1e9
    return stpi_report(
        torch,
        args,
        (params, B, seq, base_rss_kb),
        step_ms_median=round(median(0) * 1e3, 3),
        step_ms_min=round(min(t[0] for t in times) * 1e3, 3),
        forward_ms=round(median(1) * 1e3, 3),
        backward_ms=round(median(2) * 1e3, 3),
        optimizer_ms=round(median(3) * 1e3, 3),
        samples_per_s=round(B / median(0), 3),
        tokens_per_s=round(B * seq / median(0), 1),
        model_gflop_per_step=round(gflop, 2),
        achieved_gflops=round(gflop / median(0), 2),
    )


def stpi_infer(args: argparse.Namespace) -> dict:
    """Times one action chunk of `stpi-bench infer --preset P --chunk-only`: the plan (one VLM
    forward, its keys/values kept) and T Euler steps of the fused dual generator over that cache,
    in eager PyTorch and, with --compile, under `torch.compile` (interleaved, one iteration of
    each in turn), all under `torch.inference_mode()`."""
    import signal

    import torch
    from torch.utils.flop_counter import FlopCounterMode

    base_rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    net = build_stpi(args)
    model, batch, B, steps = net.model.eval(), net.batch, args.batch, args.steps
    params = sum(p.numel() for p in model.parameters())

    def velocity(cache, noisy, tau):
        return model.velocity(cache, noisy, tau, masked=True)

    def chunk(plan, velocity) -> tuple[float, float, float]:
        t0 = time.perf_counter()
        _, cache = plan(batch)
        t1 = time.perf_counter()
        actions = torch.randn(B, net.horizon, net.action_dim)
        for i in range(steps):
            tau = torch.full((B,), i / steps)
            actions = actions + velocity(cache, actions, tau) / steps
        t2 = time.perf_counter()
        return t2 - t0, t1 - t0, t2 - t1

    variants = {"eager": (model.plan, velocity)}
    result = {}
    with torch.inference_mode():
        with FlopCounterMode(display=False) as counter:
            chunk(*variants["eager"])
        gflop = counter.get_total_flops() / 1e9
        if args.compile:
            compiled = (torch.compile(model.plan), torch.compile(velocity))

            def out_of_time(*_):
                raise TimeoutError(f"compiling took over {args.compile_budget_s} s")

            signal.signal(signal.SIGALRM, out_of_time)
            signal.alarm(args.compile_budget_s)
            start = time.perf_counter()
            try:
                chunk(*compiled)
                variants["compiled"] = compiled
                result["compile_s"] = round(time.perf_counter() - start, 1)
            except Exception as e:  # noqa: BLE001 — any failure is the figure to report
                result["compile_error"] = f"{type(e).__name__}: {e}"[:500]
            finally:
                signal.alarm(0)
        for _ in range(args.warmup):
            for v in variants.values():
                chunk(*v)
        times = {name: [] for name in variants}
        for _ in range(args.iters):
            for name, v in variants.items():
                times[name].append(chunk(*v))

    def summary(t: list) -> dict:
        ms = lambda i: [x[i] * 1e3 for x in t]
        return {
            "chunk_ms_p50": round(percentile(ms(0), 0.5), 3),
            "chunk_ms_p90": round(percentile(ms(0), 0.9), 3),
            "plan_ms_p50": round(percentile(ms(1), 0.5), 3),
            "sample_ms_p50": round(percentile(ms(2), 0.5), 3),
            "euler_step_ms_p50": round(percentile(ms(2), 0.5) / steps, 3),
        }

    return stpi_report(
        torch,
        args,
        (params, B, net.seq, base_rss_kb),
        sampler_steps=steps,
        iters=args.iters,
        **{name: summary(t) for name, t in times.items()},
        **result,
        model_gflop_per_chunk=round(gflop, 2),
    )


def stpi_report(torch, args, shape: tuple, **figures) -> dict:
    """One JSON report of a `--stpi` run: what ran, `figures`, then the machine's state."""
    params, batch, seq, base_rss_kb = shape
    return {
        "impl": "pytorch",
        "torch": torch.__version__,
        "threads": args.threads,
        "attn": args.attn,
        "preset": args.stpi,
        "params": params,
        "batch": batch,
        "vlm_tokens": seq,
        **figures,
        "matmul_gflops": round(matmul_gflops(torch), 2),
        "base_rss_mb": round(base_rss_kb / 1024, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "loadavg_1m": round(os.getloadavg()[0], 2),
    }


def percentile(values: list, q: float) -> float:
    """The `q` quantile by nearest rank, as `stpi-bench` takes it."""
    values = sorted(values)
    rank = min(max(math.ceil(q * len(values)), 1), len(values))
    return values[rank - 1]


def matmul_gflops(torch, n: int = 1024, reps: int = 5) -> float:
    a = torch.randn(n, n)
    b = torch.randn(n, n)
    for _ in range(2):
        a @ b
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best / 1e9


def main() -> None:
    args = parse_args()
    import torch

    torch.set_num_threads(args.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    if args.stpi:
        print(json.dumps(stpi_infer(args) if args.infer else stpi_step(args)))
        return
    import transformers
    from transformers import GemmaConfig, GemmaModel

    torch.manual_seed(args.seed)
    config = GemmaConfig(
        vocab_size=args.vocab,
        hidden_size=args.width,
        intermediate_size=args.mlp,
        num_hidden_layers=args.depth,
        num_attention_heads=args.heads,
        num_key_value_heads=args.kv_heads,
        head_dim=args.head_dim,
        hidden_act="gelu_pytorch_tanh",
        rms_norm_eps=1e-6,
        max_position_embeddings=max(args.seq, 8),
        attention_dropout=0.0,
        attn_implementation=args.attn,
    )
    model = GemmaModel(config).train()
    x = torch.randn(args.batch, args.seq, args.width)

    def step() -> float:
        for p in model.parameters():
            p.grad = None
        t0 = time.perf_counter()
        out = model(inputs_embeds=x, use_cache=False).last_hidden_state
        loss = out.pow(2).mean()
        loss.backward()
        return time.perf_counter() - t0

    for _ in range(args.warmup):
        step()
    times = [step() for _ in range(args.iters)]
    median = statistics.median(times)

    tokens = args.batch * args.seq
    linear_weights = sum(m.weight.numel() for m in model.modules() if isinstance(m, torch.nn.Linear))
    attn_flops = 4 * args.batch * args.heads * args.seq**2 * args.head_dim * args.depth
    fwd_flops = 2 * tokens * linear_weights + attn_flops
    step_flops = 3 * fwd_flops
    peak_rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    result = {
        "impl": "pytorch",
        "torch": torch.__version__,
        "transformers": transformers.__version__,
        "threads": args.threads,
        "attn": args.attn,
        "config": {
            "width": args.width, "depth": args.depth, "heads": args.heads, "kv_heads": args.kv_heads,
            "head_dim": args.head_dim, "mlp": args.mlp, "vocab": args.vocab, "seq": args.seq,
            "batch": args.batch, "warmup": args.warmup, "iters": args.iters, "dtype": "float32",
        },
        "params": sum(p.numel() for p in model.parameters()),
        "step_ms_median": round(median * 1e3, 3),
        "step_ms_min": round(min(times) * 1e3, 3),
        "tokens_per_s": round(tokens / median, 1),
        "model_gflop_per_step": round(step_flops / 1e9, 3),
        "achieved_gflops": round(step_flops / median / 1e9, 2),
        "matmul_gflops": round(matmul_gflops(torch), 2),
        "peak_rss_mb": round(peak_rss_kb / 1024, 1),
        "loadavg_1m": round(os.getloadavg()[0], 2),  # > threads means other work shared the cores
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
