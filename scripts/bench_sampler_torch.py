#!/usr/bin/env python3
"""PyTorch side of the sampler benchmark: the same HOIDiT architecture (written from the spec,
spec §2), run the way the released code runs it (eager, no K/V caching, CFG as two forwards),
two-stage 50-step generation at the paper sizes. Prints JSON.

    pip install torch
    python3 scripts/bench_sampler_torch.py [--batch N] [--cfg S] [--steps N] [--reps N] [--warmup N]
    cargo run --release -p flowhoi-flow --example bench_sampler -- [same flags]

Only the network and the Euler loop are timed here (guidance and inpainting cost little);
both sides use random weights.
"""
import argparse
import json
import math
import time

import torch
from torch import nn


class Block(nn.Module):
    def __init__(self, d, ff, heads):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, heads)
        self.cross_attn = nn.MultiheadAttention(d, heads)
        self.norm1, self.norm_ca, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.linear1, self.linear2 = nn.Linear(d, ff), nn.Linear(ff, d)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 9 * d))

    def forward(self, h, c, text, kpm):
        m = self.ada(c).chunk(9, dim=-1)
        mod = lambda u, s, k: u * (1 + k) + s
        u = mod(self.norm1(h), m[0], m[1])
        h = h + m[2] * self.self_attn(u, u, u, need_weights=False)[0]
        u = mod(self.norm_ca(h), m[3], m[4])
        h = h + m[5] * self.cross_attn(u, text, text, key_padding_mask=kpm, need_weights=False)[0]
        u = mod(self.norm2(h), m[6], m[7])
        return h + m[8] * self.linear2(nn.functional.gelu(self.linear1(u)))


class Dit(nn.Module):
    def __init__(self, f, d, ff, layers, heads, pose_cond):
        super().__init__()
        self.f, self.d, self.pose_cond = f, d, pose_cond
        c_in = f + (f if pose_cond else 0) + 256
        self.embed = nn.Linear(c_in, d)
        self.time = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.text_proj = nn.Sequential(nn.Linear(1024, d), nn.LayerNorm(d))
        self.bps = nn.Sequential(nn.Linear(3072, 512), nn.ReLU(), nn.Linear(512, 256))
        self.blocks = nn.ModuleList([Block(d, ff, heads) for _ in range(layers)])
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        self.final = nn.Linear(d, f)
        pos = torch.arange(5000).float()[:, None]
        div = torch.exp(torch.arange(0, d, 2).float() * (-math.log(10000.0) / d))
        pe = torch.zeros(5000, 1, d)
        pe[:, 0, 0::2], pe[:, 0, 1::2] = torch.sin(pos * div), torch.cos(pos * div)
        self.register_buffer("pe", pe)

    def forward(self, x, t, emb, kpm, bps, x_start, uncond):
        # x: [T, B, F] sequence-first as upstream.
        T, B, _ = x.shape
        half = self.d // 2
        freqs = torch.exp(-math.log(10000) * torch.arange(half, dtype=torch.float32) / half)
        a = t[:, None] * freqs[None]
        c = self.time(torch.cat([torch.cos(a), torch.sin(a)], dim=-1))[None]
        text = self.text_proj(torch.zeros_like(emb) if uncond else emb).permute(1, 0, 2)
        parts = [x]
        if self.pose_cond:
            parts.append(x_start)
        parts.append(self.bps(bps)[None].expand(T, B, 256))
        h = self.embed(torch.cat(parts, dim=-1)) + self.pe[:T]
        for blk in self.blocks:
            h = blk(h, c, text, kpm)
        shift, scale = self.final_ada(c).chunk(2, dim=-1)
        return self.final(nn.functional.layer_norm(h, (self.d,), eps=1e-6) * (1 + scale) + shift)


def sample(model, x, emb, kpm, bps, x_start, steps, cfg, sigma=1e-4):
    for i in range(steps):
        t = torch.full((x.shape[1],), i / steps, dtype=torch.float32)
        xc = model(x, t, emb, kpm, bps, x_start, False)
        if cfg != 1.0:
            xu = model(x, t, emb, kpm, bps, x_start, True)
            xc = xu + cfg * (xc - xu)
        v = (xc - (1 - sigma) * x) / torch.clamp(1 - (1 - sigma) * t[None, :, None], min=1e-6)
        x = x + v / steps
    return x


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--cfg", type=float, default=2.5)
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--reps", type=int, default=3, help="timed runs (the median is reported)")
    p.add_argument("--warmup", type=int, default=1, help="untimed runs first")
    a = p.parse_args()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    grasp = Dit(108, 256, 512, 8, 8, False).eval()
    inter = Dit(117, 512, 1024, 8, 8, True).eval()
    B = a.batch
    emb = torch.randn(B, 77, 1024) * 0.1
    kpm = torch.zeros(B, 77, dtype=torch.bool)
    bps = torch.randn(B, 3072) * 0.05

    def run():
        t0 = time.perf_counter()
        with torch.no_grad():
            g = sample(grasp, torch.randn(50, B, 108), emb, kpm, bps, None, a.steps, a.cfg)
            xs = torch.zeros(200, B, 117)
            xs[:50, :, :108] = g
            sample(inter, torch.randn(200, B, 117), emb, kpm, bps, xs, a.steps, a.cfg)
        return time.perf_counter() - t0

    for _ in range(a.warmup):
        run()
    times = sorted(run() for _ in range(max(a.reps, 1)))
    print(json.dumps({"backend": "torch-eager-cpu", "torch": torch.__version__, "threads": 2, "batch": B,
                      "steps": a.steps, "cfg": a.cfg, "median_s": times[len(times) // 2],
                      "per_sequence_s": times[len(times) // 2] / B,
                      "times_s": times}))


if __name__ == "__main__":
    main()
