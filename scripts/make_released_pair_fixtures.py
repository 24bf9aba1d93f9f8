#!/usr/bin/env python3
"""Writes a tiny *released-layout* checkpoint pair for flowhoi's `Generator::from_dir` test
(run from the repository root; needs only numpy):

    python3 scripts/make_released_pair_fixtures.py

Output, crates/flowhoi/tests/fixtures/released_pair/{grasp,interaction}/:
  args.json            the released training options (spec 7.1 field names);
  model000000300.pt    torch.save({'model': state_dict, 'step': 300}) in the ZIP container
                       (spec 7.3): data.pkl (pickle protocol 2, tensors as
                       torch._utils._rebuild_tensor_v2 over persistent 'storage' ids),
                       data/<k> little-endian float32 storages, byteorder, version;
  Mean.npy, Std.npy    the dataset statistics (108-D grasp, 117-D interaction).

and crates/flowhoi/tests/fixtures/released_scene/interaction/, the same files for a HOT3D-style
scene interaction model (`dit_version = "scene"`, point fusion and occupancy ViT) from the
official scene fixture C_scene_dit/weights.safetensors (its Perceiver has 4 latents, read off
the checkpoint; the released factory's 8 Perceiver heads apply, spec 3.1).

The weights are the official tiny fixtures' (tests/fixtures/flowhoi-official:
B_grasp_dit/weights_nopose.safetensors for the grasp stage, A_base_dit/weights.safetensors for
the interaction stage), with the BPS branch left out (`use_bps = false`: the 512 x 3072 BPS
encoder alone would be 6 MB) and the text projection re-drawn for 64-D text features, the
width of the tiny flan-t5 fixture in crates/text/tests/fixtures/tiny-t5 (the released rule
takes the text width from `t5_model_name`, 1024 for flan-t5-large; flowhoi takes it from the
checkpoint's `text_proj.0.weight` where the two disagree). The pickle is written
with the standard library, emitting the same opcodes torch.save does, so torch is not needed.
"""
import collections
import io
import json
import os
import pickle
import struct
import sys
import types
import zipfile

import numpy as np

SHARED = os.path.join("tests", "fixtures", "flowhoi-official")
OUT = os.path.join("crates", "flowhoi", "tests", "fixtures", "released_pair")
OUT_SCENE = os.path.join("crates", "flowhoi", "tests", "fixtures", "released_scene")
TEXT_DIM = 64
STEP = 300


def read_safetensors(path):
    with open(path, "rb") as f:
        blob = f.read()
    (n,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + n])
    data = blob[8 + n :]
    out = {}
    for key, v in header.items():
        if key == "__metadata__":
            continue
        assert v["dtype"] == "F32", (key, v["dtype"])
        a, b = v["data_offsets"]
        out[key] = np.frombuffer(data[a:b], dtype="<f4").reshape(v["shape"]).copy()
    return out


# Stand-ins for the two torch globals a checkpoint pickle names, so that the standard pickler
# writes `ctorch\nFloatStorage\n` and `ctorch._utils\n_rebuild_tensor_v2\n` as torch.save does.
_torch = types.ModuleType("torch")
_utils = types.ModuleType("torch._utils")


class FloatStorage:
    pass


def _rebuild_tensor_v2(*args):
    raise RuntimeError("only written, never loaded here")


FloatStorage.__module__ = "torch"
FloatStorage.__qualname__ = FloatStorage.__name__ = "FloatStorage"
_rebuild_tensor_v2.__module__ = "torch._utils"
_rebuild_tensor_v2.__qualname__ = _rebuild_tensor_v2.__name__ = "_rebuild_tensor_v2"
_torch.FloatStorage = FloatStorage
_torch._utils = _utils
_utils._rebuild_tensor_v2 = _rebuild_tensor_v2
sys.modules.setdefault("torch", _torch)
sys.modules.setdefault("torch._utils", _utils)


class _Storage:
    def __init__(self, key, numel):
        self.key, self.numel = key, numel


class _Tensor:
    def __init__(self, key, shape):
        self.key, self.shape = key, tuple(int(s) for s in shape)

    def __reduce__(self):
        numel = int(np.prod(self.shape)) if self.shape else 1
        stride, acc = [], 1
        for s in reversed(self.shape):
            stride.append(acc)
            acc *= s
        stride = tuple(reversed(stride))
        return (
            _rebuild_tensor_v2,
            (_Storage(self.key, numel), 0, self.shape, stride, False, collections.OrderedDict()),
        )


class _Pickler(pickle.Pickler):
    def persistent_id(self, obj):
        if isinstance(obj, _Storage):
            return ("storage", FloatStorage, obj.key, "cpu", obj.numel)
        return None


def torch_save(state_dict, path):
    """torch.save({'model': state_dict, 'step': STEP}, path) in the ZIP container."""
    tensors = collections.OrderedDict()
    storages = []
    for k, (name, arr) in enumerate(state_dict.items()):
        tensors[name] = _Tensor(str(k), arr.shape)
        storages.append((str(k), np.ascontiguousarray(arr, dtype="<f4").tobytes()))
    buf = io.BytesIO()
    _Pickler(buf, protocol=2).dump({"model": tensors, "step": STEP})
    root = os.path.splitext(os.path.basename(path))[0]
    tmp = path + ".tmp"
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED) as z:
        # Fixed timestamps: the same weights give the same file.
        def put(name, data):
            z.writestr(zipfile.ZipInfo(f"{root}/{name}", date_time=(1980, 1, 1, 0, 0, 0)), data)

        put("data.pkl", buf.getvalue())
        put("byteorder", "little")
        for key, raw in storages:
            put(f"data/{key}", raw)
        put("version", "3\n")
    os.replace(tmp, path)


def args_json(kw, njoints):
    return {
        "arch": kw["arch"],
        "dataset": kw["dataset"],
        "latent_dim": kw["latent_dim"],
        "ff_size": kw["ff_size"],
        "layers": kw["num_layers"],
        "heads": kw["num_heads"],
        "dropout": kw["dropout"],
        "cond_mask_prob": kw["cond_mask_prob"],
        "t5_model_name": kw["t5_model_name"],
        "use_pose_cond": kw["use_pose_cond"],
        "pose_cond_type": kw["pose_cond_type"],
        "grasp_frame": 49,
        "use_bps": False,
        "bps_dim": kw["bps_dim"],
        "bps_hidden_dim": kw["bps_hidden_dim"],
        "use_flow_matching": True,
        "sigma_min": 1e-4,
        "num_sampling_steps": 50,
        "dit_version": "base",
        # The grasp model's 108-D layout is the released `--traj_only --hands_only`.
        "traj_only": njoints == 108,
        "hands_only": njoints == 108,
    }


def scene_args_json(kw):
    """The options of a released HOT3D-style scene run (spec 3.1, 7.2 field names)."""
    a = args_json(kw, 117)
    a.update({
        "dit_version": "scene",
        "use_scene_fusion": kw["use_scene_fusion"],
        "scene_fusion_spatial_dim": kw["scene_fusion_spatial_dim"],
        "scene_fusion_semantic_dim": kw["scene_fusion_semantic_dim"],
        "scene_fusion_hidden_dim": kw["scene_fusion_hidden_dim"],
        "scene_fusion_xyz_freqs": kw["scene_fusion_xyz_freqs"],
        "scene_fusion_xyz_enc_dim": kw["scene_fusion_xyz_enc_dim"],
        "use_scene_global": kw["use_scene_global"],
        "scene_size": kw["scene_size"],
        "scene_channels": kw["scene_channels"],
        "vit_dim": kw["vit_dim"],
        "vit_depth": kw["vit_depth"],
        "vit_heads": kw["vit_heads"],
        "vit_mlp_dim": kw["vit_mlp_dim"],
        "feed_scene_inputs": True,
    })
    return a


def stage(name, weights, manifest, manifest_key, njoints, seed, out_root=OUT, scene=False):
    rng = np.random.default_rng(seed)
    sd = read_safetensors(os.path.join(SHARED, weights))
    with open(os.path.join(SHARED, manifest)) as f:
        kw = json.load(f)["constructor_kwargs"]
    if manifest_key is not None:
        kw = kw[manifest_key]
    sd = collections.OrderedDict((k, v) for k, v in sd.items() if not k.startswith("bps_encoder."))
    # The input embedding reads [x, pose condition, BPS embedding]; without BPS it loses the
    # last bps_hidden_dim columns.
    emb = sd["input_process.poseEmbedding.weight"]
    sd["input_process.poseEmbedding.weight"] = np.ascontiguousarray(emb[:, : -kw["bps_hidden_dim"]])
    d = sd["text_proj.0.weight"].shape[0]
    sd["text_proj.0.weight"] = (rng.standard_normal((d, TEXT_DIM)) / np.sqrt(TEXT_DIM)).astype("<f4")
    out = os.path.join(out_root, name)
    os.makedirs(out, exist_ok=True)
    torch_save(sd, os.path.join(out, f"model{STEP:09d}.pt"))
    with open(os.path.join(out, "args.json"), "w") as f:
        json.dump(scene_args_json(kw) if scene else args_json(kw, njoints), f, indent=2)
    np.save(os.path.join(out, "Mean.npy"), (0.05 * rng.standard_normal(njoints)).astype("<f4"))
    np.save(os.path.join(out, "Std.npy"), rng.uniform(0.05, 0.5, njoints).astype("<f4"))


def main():
    stage("grasp", "B_grasp_dit/weights_nopose.safetensors", "B_grasp_dit/manifest.json",
          "weights_nopose.safetensors", 108, 1)
    stage("interaction", "A_base_dit/weights.safetensors", "A_base_dit/manifest.json", None,
          117, 2)
    print("wrote", OUT)
    stage("interaction", "C_scene_dit/weights.safetensors", "C_scene_dit/manifest.json",
          "weights.safetensors", 117, 3, out_root=OUT_SCENE, scene=True)
    print("wrote", OUT_SCENE)


if __name__ == "__main__":
    main()
