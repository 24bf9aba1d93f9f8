#!/usr/bin/env python3
"""Writes the checkpoint-format fixtures of flowhoi-flow (run from the repository root).

    pip install torch safetensors
    python3 scripts/make_flow_fixtures.py

From the official A_base_dit fixture weights (tests/fixtures/flowhoi-official/A_base_dit):
  tiny_model.pt         torch.save({'model': state_dict, 'opt': {...}, 'step': 200000}) in the
                        ZIP container, the training loop's checkpoint layout (spec 7.3);
  tiny_model_legacy.pt  the bare state dict in the legacy (pre-1.6) container;
  args.json             the options the A model was built with, in the released args.json form.
Python is needed only to regenerate these files.
"""
import json
import os

import torch
from safetensors.torch import load_file

SRC = os.path.join("tests", "fixtures", "flowhoi-official", "A_base_dit")
OUT = os.path.join("crates", "flow", "tests", "fixtures")


def main():
    os.makedirs(OUT, exist_ok=True)
    sd = load_file(os.path.join(SRC, "weights.safetensors"))
    torch.save({"model": sd, "opt": {"lr": torch.tensor(1e-4)}, "step": 200000},
               os.path.join(OUT, "tiny_model.pt"))
    torch.save(sd, os.path.join(OUT, "tiny_model_legacy.pt"), _use_new_zipfile_serialization=False)
    with open(os.path.join(SRC, "manifest.json")) as f:
        kw = json.load(f)["constructor_kwargs"]
    args = {
        "arch": kw["arch"], "dataset": kw["dataset"], "latent_dim": kw["latent_dim"],
        "ff_size": kw["ff_size"], "layers": kw["num_layers"], "heads": kw["num_heads"],
        "dropout": kw["dropout"], "cond_mask_prob": kw["cond_mask_prob"],
        "t5_model_name": kw["t5_model_name"], "use_pose_cond": kw["use_pose_cond"],
        "pose_cond_type": kw["pose_cond_type"], "grasp_frame": kw["grasp_frame"],
        "use_bps": kw["use_bps"], "bps_dim": kw["bps_dim"], "bps_hidden_dim": kw["bps_hidden_dim"],
        "use_flow_matching": True, "sigma_min": 1e-4, "num_sampling_steps": 50,
        "dit_version": "base", "traj_only": False,
    }
    with open(os.path.join(OUT, "args.json"), "w") as f:
        json.dump(args, f, indent=2)
    print("wrote", OUT)


if __name__ == "__main__":
    main()
