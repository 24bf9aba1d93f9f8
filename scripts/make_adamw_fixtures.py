"""The reference for flowhoi-train's optimizer: PyTorch's AdamW with global gradient-norm
clipping, as a training loop uses them, on three small parameters for 50 steps.

Writes crates/train/tests/fixtures/adamw_torch.npz:
  p{i}_init, p{i}_final   float32 parameters before and after the 50 steps
  g{i}                    float32 gradients, [50, *shape] (every fifth step scaled by 20, so
                          that clipping at 1.0 acts on some steps and not on others)
  lr                      float64 learning rate of each step (5 warm-up steps, then linear
                          annealing to 0, as TrainConfig::lr_at)
  norm                    float64 total gradient norm of each step before clipping, as
                          torch.nn.utils.clip_grad_norm_ returns it
  hyper                   float64 [beta1, beta2, eps, weight_decay, max_norm]

Requires numpy and torch (PyPI); run from the repository root:
    python3 scripts/make_adamw_fixtures.py
"""
import os

import numpy as np
import torch

STEPS, PEAK, WARMUP = 50, 1e-3, 5
BETA1, BETA2, EPS, WD, MAX_NORM = 0.9, 0.999, 1e-8, 0.01, 1.0
SHAPES = [(4, 3), (5,), (2, 2, 3)]


def lr_at(step):
    if step < WARMUP:
        return PEAK * (step + 1) / WARMUP
    return PEAK * (STEPS - step) / (STEPS - WARMUP)


def main():
    rng = np.random.default_rng(20261221)
    init = [rng.standard_normal(s).astype(np.float32) for s in SHAPES]
    grads = [rng.standard_normal((STEPS,) + s).astype(np.float32) * 0.1 for s in SHAPES]
    for g in grads:
        g[::5] *= 20.0
    params = [torch.nn.Parameter(torch.from_numpy(p.copy())) for p in init]
    opt = torch.optim.AdamW(params, lr=PEAK, betas=(BETA1, BETA2), eps=EPS, weight_decay=WD)
    lrs, norms = [], []
    for k in range(STEPS):
        for p, g in zip(params, grads):
            p.grad = torch.from_numpy(g[k].copy())
        norms.append(float(torch.nn.utils.clip_grad_norm_(params, MAX_NORM)))
        lr = lr_at(k)
        for group in opt.param_groups:
            group["lr"] = lr
        lrs.append(lr)
        opt.step()
    out = {"lr": np.array(lrs), "norm": np.array(norms),
           "hyper": np.array([BETA1, BETA2, EPS, WD, MAX_NORM])}
    for i, (p0, p, g) in enumerate(zip(init, params, grads)):
        out[f"p{i}_init"] = p0
        out[f"p{i}_final"] = p.detach().numpy().astype(np.float32)
        out[f"g{i}"] = g
    path = os.path.join("crates", "train", "tests", "fixtures", "adamw_torch.npz")
    np.savez(path, **out)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
