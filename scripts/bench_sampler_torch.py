#!/usr/bin/env python3
"""PyTorch side of the sampler benchmark: the same HOIDiT architecture (written from the spec,
spec §2), run the way the released code runs it (eager, no K/V caching, CFG as two forwards),
two-stage 50-step generation at the paper sizes. Prints JSON.

    pip install torch
    python3 scripts/bench_sampler_torch.py [--batch N] [--cfg S] [--steps N] [--reps N] [--warmup N]
    cargo run --release -p flowhoi-flow --example bench_sampler -- [same flags]

Only the network and the Euler loop are timed here (guidance and inpainting cost little);
both sides use random weights.

    python3 scripts/bench_sampler_torch.py --scene-forward
    cargo run --release -p flowhoi-flow --example bench_scene

`--scene-forward` times instead one guided forward (conditional and unconditional pass) of
the HOT3D scene model's DiT at the released widths (spec §3.6-3.7: 12-chunk blocks with a
scene cross-attention over 256 tokens, the global token added to the conditional pass's time
condition), batch 1, 200 frames, 77 text tokens, median of 7: the per-step cost that
`bench_scene`'s `forward_cfg_ms` measures. The scene tokens and global token are given, not
encoded: the released forward also re-encodes the scene (fusion, Perceiver, ViT) on every
call, which this leaves out, so it is a lower bound on the released code's step.
"""
import argparse
import json
import math
import time

import torch
from torch import nn


class Block(nn.Module):
    def __init__(self, d, ff, heads, scene=False):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, heads)
        self.cross_attn = nn.MultiheadAttention(d, heads)
        self.norm1, self.norm_ca, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.linear1, self.linear2 = nn.Linear(d, ff), nn.Linear(ff, d)
        self.chunks = 12 if scene else 9
        if scene:
            self.scene_cross_attn, self.norm_scene = nn.MultiheadAttention(d, heads), nn.LayerNorm(d)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(d, self.chunks * d))

    def forward(self, h, c, text, kpm, scene=None):
        m = self.ada(c).chunk(self.chunks, dim=-1)
        mod = lambda u, s, k: u * (1 + k) + s
        u = mod(self.norm1(h), m[0], m[1])
        h = h + m[2] * self.self_attn(u, u, u, need_weights=False)[0]
        u = mod(self.norm_ca(h), m[3], m[4])
        h = h + m[5] * self.cross_attn(u, text, text, key_padding_mask=kpm, need_weights=False)[0]
        if scene is not None:
            u = mod(self.norm_scene(h), m[6], m[7])
            h = h + m[8] * self.scene_cross_attn(u, scene, scene, need_weights=False)[0]
        u = mod(self.norm2(h), m[-3], m[-2])
        return h + m[-1] * self.linear2(nn.functional.gelu(self.linear1(u)))


class Dit(nn.Module):
    def __init__(self, f, d, ff, layers, heads, pose_cond, scene=False):
        super().__init__()
        self.f, self.d, self.pose_cond = f, d, pose_cond
        c_in = f + (f if pose_cond else 0) + 256
        self.embed = nn.Linear(c_in, d)
        self.time = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.text_proj = nn.Sequential(nn.Linear(1024, d), nn.LayerNorm(d))
        self.bps = nn.Sequential(nn.Linear(3072, 512), nn.ReLU(), nn.Linear(512, 256))
        self.blocks = nn.ModuleList([Block(d, ff, heads, scene) for _ in range(layers)])
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        self.final = nn.Linear(d, f)
        pos = torch.arange(5000).float()[:, None]
        div = torch.exp(torch.arange(0, d, 2).float() * (-math.log(10000.0) / d))
        pe = torch.zeros(5000, 1, d)
        pe[:, 0, 0::2], pe[:, 0, 1::2] = torch.sin(pos * div), torch.cos(pos * div)
        self.register_buffer("pe", pe)

    def forward(self, x, t, emb, kpm, bps, x_start, uncond, scene=None, glob=None):
        # x: [T, B, F] sequence-first as upstream; scene tokens [K, B, D], global token [B, D].
        T, B, _ = x.shape
        half = self.d // 2
        freqs = torch.exp(-math.log(10000) * torch.arange(half, dtype=torch.float32) / half)
        a = t[:, None] * freqs[None]
        c = self.time(torch.cat([torch.cos(a), torch.sin(a)], dim=-1))[None]
        if glob is not None and not uncond:
            c = c + glob[None]
        text = self.text_proj(torch.zeros_like(emb) if uncond else emb).permute(1, 0, 2)
        parts = [x]
        if self.pose_cond:
            parts.append(x_start)
        parts.append(self.bps(bps)[None].expand(T, B, 256))
        h = self.embed(torch.cat(parts, dim=-1)) + self.pe[:T]
        for blk in self.blocks:
            h = blk(h, c, text, kpm, scene)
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
    p.add_argument("--scene-forward", action="store_true",
                   help="time one guided forward of the scene model's DiT instead")
    a = p.parse_args()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    if a.scene_forward:
        scene_forward(a.cfg)
        return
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


def scene_forward(cfg):
    model = Dit(117, 512, 1024, 8, 8, True, scene=True).eval()
    emb = torch.randn(1, 77, 1024) * 0.1
    kpm = torch.zeros(1, 77, dtype=torch.bool)
    bps = torch.randn(1, 3072) * 0.05
    scene, glob = torch.randn(256, 1, 512), torch.randn(1, 512)
    x = torch.randn(200, 1, 117)
    t = torch.full((1,), 0.5)

    def once():
        t0 = time.perf_counter()
        with torch.no_grad():
            xc = model(x, t, emb, kpm, bps, x, False, scene, glob)
            xu = model(x, t, emb, kpm, bps, x, True, scene, glob)
            _ = xu + cfg * (xc - xu)
        return (time.perf_counter() - t0) * 1e3

    once()
    times = sorted(once() for _ in range(7))
    print(json.dumps({"backend": "torch-eager-cpu", "torch": torch.__version__, "threads": 2,
                      "model": "scene DiT, released widths", "forward_cfg_ms": times[3],
                      "times_ms": times}))


if __name__ == "__main__":
    main()
