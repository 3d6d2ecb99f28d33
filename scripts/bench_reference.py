"""PyTorch reference timing: forward + backward of a Gemma decoder stack on CPU.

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

Pinned versions: scripts/requirements-parity.txt (torch 2.9.1, transformers 5.0.0).
Run, e.g.:
    /work/venvs/parity/bin/python scripts/bench_reference.py --width 512 --depth 4 --heads 8 \\
        --kv-heads 1 --head-dim 64 --mlp 2048 --seq 256 --batch 2 --threads 2 --warmup 2 --iters 10
"""

from __future__ import annotations

import argparse
import json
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
    return p.parse_args()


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
