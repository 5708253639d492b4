#!/usr/bin/env python3
"""Reference side of `pi0 bench` on the CPU: LeRobot's PyTorch π0 at the tiny fixture config
(random weights, float32), timed the way `pi0 bench` times ours.

    python tools/bench_reference_cpu.py --shared ../shared --batch 2 --runs 10

Needs `lerobot[pi]==0.6.1`, `torch==2.11.0`, `transformers==5.5.4` (Python >= 3.12). The tiny
model is built with the helpers of `shared/tools/lerobot-reference/make_fixture.py`. Prints
one JSON line with median seconds of `sample_actions` and of forward + backward of the mean
loss, and the peak RSS.
"""
import argparse
import json
import os
import statistics
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")


def peak_rss_gib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 2**20
    return float("nan")


def timed(warmup, runs, fn):
    times = []
    for i in range(warmup + runs):
        start = time.perf_counter()
        value = fn()
        dt = time.perf_counter() - start
        print(f"# run {i} {'warmup' if i < warmup else 'timed'} {dt:.4f} s (value {value:.4f})", file=sys.stderr)
        if i >= warmup:
            times.append(dt)
    return times


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", default=os.path.join(os.path.dirname(__file__), "../../shared"))
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    sys.path.insert(0, os.path.join(args.shared, "tools/lerobot-reference"))
    import torch
    import make_fixture as mf

    torch.set_num_threads(args.threads)
    policy = mf.build_tiny_policy()
    model = policy.model
    cfg = policy.config
    b, s = args.batch, cfg.image_resolution[0]
    g = torch.Generator().manual_seed(0)
    cams = len(mf.IMAGE_KEYS)
    images = [torch.rand(b, 3, s, s, generator=g) * 2 - 1 for _ in range(cams)]
    masks = [torch.ones(b, dtype=torch.bool) for _ in range(cams)]
    length = cfg.tokenizer_max_length
    tokens = torch.randint(1, mf.TINY["vocab_size"], (b, length), generator=g)
    token_mask = torch.ones(b, length, dtype=torch.bool)
    state = torch.randn(b, cfg.max_state_dim, generator=g)
    actions = torch.randn(b, cfg.chunk_size, cfg.max_action_dim, generator=g)
    noise = torch.randn(b, cfg.chunk_size, cfg.max_action_dim, generator=g)
    t = torch.full((b,), 0.5)

    def sample():
        with torch.no_grad():
            out = model.sample_actions(images, masks, tokens, token_mask, state, noise=noise.clone())
        return float(out.abs().mean())

    def train():
        loss = model.forward(images, masks, tokens, token_mask, state, actions, noise, t).mean()
        loss.backward()
        model.zero_grad(set_to_none=True)
        return float(loss)

    # A whole optimiser step as LeRobot trains: forward, backward, global-norm clipping, AdamW
    # (openpi's pi0_libero settings).
    optim = torch.optim.AdamW(model.parameters(), lr=2.5e-5, betas=(0.9, 0.95), eps=1e-8,
                              weight_decay=1e-10)

    def step():
        loss = model.forward(images, masks, tokens, token_mask, state, actions, noise, t).mean()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optim.step()
        optim.zero_grad(set_to_none=True)
        return float(loss)

    model.eval()
    sample_times = timed(args.warmup, args.runs, sample)
    model.train()
    train_times = timed(args.warmup, args.runs, train)
    step_times = timed(args.warmup, args.runs, step)
    print(json.dumps({
        "impl": "lerobot-0.6.1-pytorch",
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "batch": b,
        "cameras": cams,
        "sample_median_s": statistics.median(sample_times),
        "train_fwd_bwd_median_s": statistics.median(train_times),
        "train_step_median_s": statistics.median(step_times),
        "peak_rss_gib": round(peak_rss_gib(), 2),
    }))


if __name__ == "__main__":
    main()
