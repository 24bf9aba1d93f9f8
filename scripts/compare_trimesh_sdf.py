#!/usr/bin/env python3
"""Times trimesh.proximity.signed_distance on the flowhoi-hoi-repr SDF fixture and prints JSON.

    python3 scripts/make_hoi_repr_fixtures.py   # once
    python3 scripts/compare_trimesh_sdf.py
    cargo bench -p flowhoi-hoi-repr --bench hoi_repr -- signed_distances

The Rust side computes the same 4200 distances; the ratio of the two medians is the number
reported in docs/benchmarks.md.
"""
import json
import os
import time

import numpy as np
import trimesh

FIX = os.path.join("crates", "hoi-repr", "tests", "fixtures", "sdf_trimesh.npz")


def main():
    d = np.load(FIX)
    rot, trans = d["world_r_obj"], d["world_t_obj"]
    world = trimesh.Trimesh(d["vertices"] @ rot.T + trans, d["faces"].astype(np.int64), process=False)
    pts = d["points"].astype(np.float64)
    times = []
    for _ in range(5):
        # A fresh mesh each run so cached BVH/rtree builds are included, as in a per-frame call.
        m = trimesh.Trimesh(world.vertices.copy(), world.faces.copy(), process=False)
        t0 = time.perf_counter()
        trimesh.proximity.signed_distance(m, pts)
        times.append(time.perf_counter() - t0)
    warm = []
    for _ in range(5):
        t0 = time.perf_counter()
        trimesh.proximity.signed_distance(world, pts)
        warm.append(time.perf_counter() - t0)
    print(json.dumps({
        "points": int(len(pts)),
        "faces": int(len(world.faces)),
        "trimesh": trimesh.__version__,
        "median_s_cold": float(np.median(times)),
        "median_s_warm": float(np.median(warm)),
    }))


if __name__ == "__main__":
    main()
