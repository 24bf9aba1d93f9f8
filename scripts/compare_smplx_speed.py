#!/usr/bin/env python3
"""Times smplx's MANO forward on CPU (float32, the smplx default) and prints JSON.

    python3 scripts/make_mano_fixtures.py      # once, writes the model
    python3 scripts/compare_smplx_speed.py
    cargo bench -p flowhoi-mano --bench mano

Same model (crates/mano/tests/fixtures/MANO_RIGHT.pkl), PCA 24, flat_hand_mean=True, batch 1
and batch 200 (one sequence), torch.no_grad(), 2 threads (the machine's cores).
"""
import json
import os
import time

import numpy as np
import torch
import smplx

MODEL = os.path.join("crates", "mano", "tests", "fixtures", "MANO_RIGHT.pkl")


def bench(layer, batch, reps):
    rng = np.random.default_rng(0)
    t = lambda a: torch.tensor(a, dtype=torch.float32)
    args = dict(
        betas=t(np.zeros((batch, 10))),
        global_orient=t(rng.normal(0, 0.5, (batch, 3))),
        hand_pose=t(rng.normal(0, 0.8, (batch, 24))),
        transl=t(rng.normal(0, 0.3, (batch, 3))),
    )
    with torch.no_grad():
        for _ in range(10):
            layer(**args)
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            layer(**args)
            times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main():
    torch.set_num_threads(2)
    out = {"torch": torch.__version__, "threads": torch.get_num_threads()}
    for batch, reps in [(1, 300), (200, 50)]:
        layer = smplx.create(MODEL, model_type="mano", is_rhand=True, use_pca=True,
                             num_pca_comps=24, flat_hand_mean=True, batch_size=batch)
        out[f"batch{batch}_median_s"] = bench(layer, batch, reps)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
