#!/usr/bin/env python3
"""Writes the seed corpora of the fuzz targets (fuzz/corpus/<target>/) from the project's own
small fixtures (run from the repository root; standard library only).

    cargo run -p flowhoi --bin flowhoi -- synth --sequences 1 --out target/fuzz-seed-synth
    python3 scripts/make_fuzz_seeds.py

Targets whose first byte chooses a mode (npz, grab_npz: odd = the archive as it is, even = an
entry wrapped in a valid archive) get that byte prepended. The URDF and manifest seeds are
written here (no third-party file is copied into the corpus).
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
        for item in items:
            prefix, path = item if isinstance(item, tuple) else (b"", item)
            name = os.path.basename(path) + (".m%d" % prefix[0] if prefix else "")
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


if __name__ == "__main__":
    main()
