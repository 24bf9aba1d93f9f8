#!/usr/bin/env python3
"""Writes the seed corpora of the fuzz targets (fuzz/corpus/<target>/) from the project's own
small fixtures (run from the repository root; standard library only).

    cargo run -p flowhoi --bin flowhoi -- synth --sequences 1 --out target/fuzz-seed-synth
    python3 scripts/make_fuzz_seeds.py

Targets whose first byte chooses a mode (npz, grab_npz: odd = the archive as it is, even = an
entry wrapped in a valid archive) get that byte prepended. The URDF, manifest, safetensors,
tokenizer, OBJ and glb seeds are written here (no third-party file is copied into the corpus).

The `pt` seeds are PyTorch files written by torch.save itself; they are made only when torch
imports (e.g. `pip install torch numpy` in a venv) and are skipped with a note otherwise.
"""
import json
import os
import random
import shutil
import struct

FIX = {
    "npy": [
        "crates/flowhoi/tests/fixtures/released_pair/grasp/Mean.npy",
        "crates/flowhoi/tests/fixtures/released_pair/grasp/Std.npy",
    ],
    "npz": [
        (b"\x01", "crates/data/tests/fixtures/gaussian.npz"),
        (b"\x01", "crates/hoi-repr/tests/fixtures/numpy_rng_seed13.npz"),
        (b"\x01", "crates/mano/tests/fixtures/chumpy_small_expected.npz"),
        (b"\x00", "crates/flowhoi/tests/fixtures/released_pair/grasp/Mean.npy"),
    ],
    "grab_npz": [
        (b"\x01", "crates/data/tests/fixtures/grab/s1/mug_drink_1.npz"),
        (b"\x01", "crates/data/tests/fixtures/grab/bad/missing_rhand.npz"),
        (b"\x01", "crates/data/tests/fixtures/hostile/forged_size.npz"),
    ],
    "mano_pickle": ["crates/mano/tests/fixtures/chumpy_small.pkl"],
    "args_json": [
        "crates/flow/tests/fixtures/args.json",
        "crates/flowhoi/tests/fixtures/released_scene/interaction/args.json",
    ],
    "t5_config": ["crates/text/tests/fixtures/tiny-t5/config.json"],
    "train_toml": [
        "configs/demo_grasp.toml",
        "configs/demo_interaction.toml",
        "configs/ablation_grasp_velocity.toml",
    ],
    "ply_scene": [
        "crates/scene-tokens/tests/fixtures/cloud_ascii.ply",
        "crates/scene-tokens/tests/fixtures/cloud_be.ply",
    ],
    "ply_mesh": [
        "crates/data/tests/fixtures/grab/tools/object_meshes/contact_meshes/mug.ply",
        "crates/data/tests/fixtures/grab117/tools/object_meshes/contact_meshes/ellipsoid.ply",
    ],
}

URDF = """<?xml version="1.0"?>
<robot name="two_links">
  <link name="base">
    <collision><geometry><box size="0.1 0.1 0.02"/></geometry></collision>
    <inertial><mass value="0.5"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
  </link>
  <link name="finger">
    <collision><origin xyz="0 0 0.02"/><geometry><box size="0.02 0.02 0.04"/></geometry></collision>
  </link>
  <joint name="joint_0" type="revolute">
    <parent link="base"/><child link="finger"/>
    <origin xyz="0 0 0.01" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.47" upper="1.6" effort="0.7" velocity="6.28"/>
  </joint>
</robot>
"""


def main():
    out = os.path.join("fuzz", "corpus")
    for target, items in FIX.items():
        d = os.path.join(out, target)
        os.makedirs(d, exist_ok=True)
        written = set()
        for item in items:
            prefix, path = item if isinstance(item, tuple) else (b"", item)
            name = os.path.basename(path) + (".m%d" % prefix[0] if prefix else "")
            if os.path.exists(os.path.join(d, name)) and name in written:
                name = os.path.basename(os.path.dirname(path)) + "_" + name
            written.add(name)
            with open(path, "rb") as f:
                data = f.read()
            with open(os.path.join(d, name), "wb") as f:
                f.write(prefix + data)
    d = os.path.join(out, "urdf")
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, "two_links.urdf"), "w") as f:
        f.write(URDF)
    # A manifest as DatasetWriter writes it, from a 1-sequence `flowhoi synth` run if one is
    # at target/fuzz-seed-synth (else a skeleton that fails early but names every key).
    d = os.path.join(out, "manifest")
    os.makedirs(d, exist_ok=True)
    src = os.path.join("target", "fuzz-seed-synth", "manifest.json")
    if os.path.exists(src):
        shutil.copy(src, os.path.join(d, "synth_manifest.json"))
    with open(os.path.join(d, "empty_object.json"), "w") as f:
        json.dump({}, f)
    rng = random.Random(30)
    for target in ["roundtrip_npy", "roundtrip_ply"]:
        d = os.path.join(out, target)
        os.makedirs(d, exist_ok=True)
        for k in range(3):
            n = 14 * 4 * (k + 1) + 4
            data = bytes([k + 1, 3, 2, 5]) + struct.pack(
                "<%df" % (n // 4), *[rng.uniform(-2, 2) for _ in range(n // 4)]
            )
            with open(os.path.join(d, "seed_%d" % k), "wb") as f:
                f.write(data)
    write_safetensors_seeds(out)
    write_tokenizer_seeds(out)
    write_obj_seeds(out)
    write_glb_seeds(out)
    write_pt_seeds(out)


def safetensors_bytes(tensors):
    """The safetensors layout: u64 LE header length, a JSON header of dtype, shape and byte
    offsets per tensor (sorted by name), then the tensors' bytes."""
    header, blob = {}, b""
    for name, (dtype, shape, data) in sorted(tensors.items()):
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(blob), len(blob) + len(data)]}
        blob += data
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    return struct.pack("<Q", len(h)) + h + blob


def f32s(values):
    return struct.pack("<%df" % len(values), *values)


def write_safetensors_seeds(out):
    d = os.path.join(out, "safetensors")
    os.makedirs(d, exist_ok=True)
    weights = {
        "blocks.0.weight": ("F32", [2, 3], f32s([0.5, -1.0, 2.0, 0.25, 0.0, 3.5])),
        "blocks.0.bias": ("F16", [3], struct.pack("<3e", 1.0, -0.5, 0.125)),
        "norm.weight": ("BF16", [2], bytes([0x80, 0x3F, 0x00, 0xC0])),
        "scale": ("F64", [], struct.pack("<d", 0.75)),
    }
    with open(os.path.join(d, "weights.safetensors"), "wb") as f:
        f.write(safetensors_bytes(weights))
    d = os.path.join(out, "scene_features")
    os.makedirs(d, exist_ok=True)
    n = 4
    feats = {
        "coords": ("F32", [n, 3], f32s([0.1 * i for i in range(3 * n)])),
        "spatial": ("F32", [n, 2], f32s([0.5] * (2 * n))),
        "semantic": ("F16", [n, 3], struct.pack("<%de" % (3 * n), *([0.25] * (3 * n)))),
        "mask": ("U8", [n], bytes([1, 1, 1, 0])),
    }
    with open(os.path.join(d, "features.safetensors"), "wb") as f:
        f.write(safetensors_bytes(feats))
    # roundtrip_safetensors: tensors separated by 0xFF, each a rank byte, a byte per dimension
    # and f32 values (none of whose bytes is 0xFF).
    d = os.path.join(out, "roundtrip_safetensors")
    os.makedirs(d, exist_ok=True)
    parts = [bytes([2, 2, 3]) + f32s([0.5, -1.0, 2.0, 0.25, 0.0, 3.5]), bytes([1, 4]) + f32s([1.0, 2.0]), bytes([0]) + f32s([7.0])]
    with open(os.path.join(d, "three_tensors"), "wb") as f:
        f.write(b"\xff".join(parts))
    # roundtrip_npz: the same parts, each ending in a byte that picks the array's name.
    d = os.path.join(out, "roundtrip_npz")
    os.makedirs(d, exist_ok=True)
    parts = [bytes([2, 2, 3]) + f32s([0.5, -1.0, 2.0, 0.25, 0.0, 3.5]) + bytes([0]), bytes([1, 4]) + f32s([1.0, 2.0]) + bytes([6])]
    with open(os.path.join(d, "two_arrays"), "wb") as f:
        f.write(b"\xff".join(parts))


def write_tokenizer_seeds(out):
    """A small SentencePiece-Unigram tokenizer.json in the layout of the tiny T5 fixture (its
    first pieces, without the 200 KB precompiled normaliser), and a WordLevel one."""
    d = os.path.join(out, "tokenizer")
    os.makedirs(d, exist_ok=True)
    with open("crates/text/tests/fixtures/tiny-t5/tokenizer.json", encoding="utf-8") as f:
        tok = json.load(f)
    tok["normalizer"] = {"type": "Sequence", "normalizers": [{"type": "Replace", "pattern": {"Regex": " {2,}"}, "content": " "}]}
    tok["model"]["vocab"] = tok["model"]["vocab"][:48]
    with open(os.path.join(d, "unigram.json"), "w", encoding="utf-8") as f:
        json.dump(tok, f, ensure_ascii=False)
    words = ["<pad>", "</s>", "<unk>", "pick", "up", "the", "mug", "and", "drink", "open", "drawer"]
    wl = {
        "version": "1.0", "truncation": None, "padding": None,
        "added_tokens": tok["added_tokens"][:2],
        "normalizer": {"type": "Lowercase"},
        "pre_tokenizer": {"type": "Whitespace"},
        "post_processor": tok["post_processor"],
        "decoder": None,
        "model": {"type": "WordLevel", "vocab": {w: i for i, w in enumerate(words)}, "unk_token": "<unk>"},
    }
    with open(os.path.join(d, "wordlevel.json"), "w", encoding="utf-8") as f:
        json.dump(wl, f)


OBJ = """# a cube, 8 cm, with normals and texture coordinates
mtllib cube.mtl
o cube
v -0.04 -0.04 -0.04
v 0.04 -0.04 -0.04
v 0.04 0.04 -0.04
v -0.04 0.04 -0.04
v -0.04 -0.04 0.04
v 0.04 -0.04 0.04
v 0.04 0.04 0.04
v -0.04 0.04 0.04
vt 0 0
vt 1 0
vt 1 1
vn 0 0 -1
vn 0 0 1
usemtl blue
g sides
f 1/1/1 3/3/1 2/2/1
f 1/1/1 4/3/1 3/3/1
f 5/1/2 6/2/2 7/3/2
f 5/1/2 7/3/2 8/3/2
f 1//1 2//1 6//1 5//1
f -5 -1 -2 -6
s off
f 1 5 8 4
f 2 3 7 6
"""


def write_obj_seeds(out):
    d = os.path.join(out, "obj")
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, "cube.obj"), "w") as f:
        f.write(OBJ)
    with open(os.path.join(d, "triangle_mm.obj"), "w") as f:
        f.write("v 0 0 0\nv 80 0 0\nv 0 80 0\nf 1 2 3\n")


def write_glb_seeds(out):
    """roundtrip_glb: a frame-count byte, then f32s: the demo's two frames (its first value
    also scales the cube) and a small synthetic pose."""
    d = os.path.join(out, "roundtrip_glb")
    os.makedirs(d, exist_ok=True)
    with open("crates/flowhoi/assets/demo/inputs.json") as f:
        demo = json.load(f)
    state = demo["state"]
    with open(os.path.join(d, "demo_frames"), "wb") as f:
        f.write(bytes([1]) + f32s(state["frame0"] + state["grasp"]))
    rng = random.Random(117)
    with open(os.path.join(d, "small_pose"), "wb") as f:
        f.write(bytes([3]) + f32s([0.08] + [rng.uniform(-0.5, 0.5) for _ in range(116)]))
    d = os.path.join(out, "init_state")
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, "demo_state.json"), "w") as f:
        json.dump(state, f)
    with open(os.path.join(d, "demo_state_indented.json"), "w") as f:
        json.dump({"grasp": state["grasp"], "frame0": state["frame0"]}, f, indent=1)


def write_pt_seeds(out):
    try:
        import torch
    except ImportError:
        print("torch does not import: fuzz/corpus/pt is left as it is")
        return
    import io
    import zipfile
    d = os.path.join(out, "pt")
    os.makedirs(d, exist_ok=True)
    state = {"model": {"w": torch.arange(6.0).reshape(2, 3), "b": torch.zeros(3, dtype=torch.float16)}}
    buf = io.BytesIO()
    torch.save(state, buf)
    with open(os.path.join(d, "zip.pt.m1"), "wb") as f:
        f.write(b"\x01" + buf.getvalue())
    buf = io.BytesIO()
    torch.save({"model_avg": {"w": torch.ones(2, 2, dtype=torch.float64)}}, buf, _use_new_zipfile_serialization=False)
    with open(os.path.join(d, "legacy.pt.m1"), "wb") as f:
        f.write(b"\x01" + buf.getvalue())
    # The structure-aware mode: data.pkl, 0xFF, storage 0, of a one-tensor checkpoint.
    buf = io.BytesIO()
    torch.save({"w": torch.arange(4.0)}, buf)
    z = zipfile.ZipFile(io.BytesIO(buf.getvalue()))
    names = z.namelist()
    pkl = z.read(next(n for n in names if n.endswith("/data.pkl")))
    storage = z.read(next(n for n in names if n.endswith("/data/0")))
    with open(os.path.join(d, "entries.m0"), "wb") as f:
        f.write(b"\x00" + pkl + b"\xff" + storage)


if __name__ == "__main__":
    main()
