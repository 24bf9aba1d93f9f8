"""Compares two .safetensors weight files tensor by tensor and prints JSON: the largest
relative difference ||a - b|| / ||a|| over the tensors, the whole-model relative difference
and the largest absolute difference. Used by scripts/train_before_after.sh.

    python3 scripts/compare_weights.py A.safetensors B.safetensors
"""
import json
import sys

import numpy as np
from safetensors.numpy import load_file


def main(a_path, b_path):
    a, b = load_file(a_path), load_file(b_path)
    if sorted(a) != sorted(b):
        raise SystemExit(f"different keys: {sorted(set(a) ^ set(b))[:10]}")
    worst, worst_key, num, den, max_abs = 0.0, None, 0.0, 0.0, 0.0
    for k in sorted(a):
        x, y = a[k].astype(np.float64), b[k].astype(np.float64)
        if x.shape != y.shape:
            raise SystemExit(f"{k}: shapes {x.shape} and {y.shape}")
        d = np.linalg.norm(x - y)
        n = np.linalg.norm(x)
        num += d * d
        den += n * n
        max_abs = max(max_abs, float(np.abs(x - y).max(initial=0.0)))
        rel = d / n if n > 0 else d
        if rel > worst:
            worst, worst_key = float(rel), k
    print(json.dumps({
        "tensors": len(a),
        "model_relative": float(np.sqrt(num / den)) if den > 0 else 0.0,
        "worst_tensor_relative": worst,
        "worst_tensor": worst_key,
        "max_abs": max_abs,
    }))


if __name__ == "__main__":
    main(*sys.argv[1:3])
