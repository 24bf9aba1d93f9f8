#!/usr/bin/env python3
"""GRAB-to-117-D fixtures for flowhoi-data's preprocessing: GRAB-format sequences (the real
pickled-dict structure, synthetic values) and the expected 117-D output computed here with
smplx (MANO), scipy (rotations) and trimesh (signed distances).

    pip install numpy scipy torch smplx chumpy-fixed trimesh rtree plyfile
    python3 scripts/make_grab117_fixtures.py     # from the repository root

MANO: the random MANO-format test models of flowhoi-mano (crates/mano/tests/fixtures/
MANO_{RIGHT,LEFT}.pkl), with GRAB's conventions: flat_hand_mean=True, 24 PCA components, zero
betas, the subject template (tools/subject_meshes/male/s1_{l,r}hand.ply) as v_template.

Writes crates/data/tests/fixtures/grab117/:
- grab/s1/ellipsoid_lift_1.npz: 360 frames at 120 Hz; object at rest, then lifted; contact
  labels that pass 6 vertices before the lift does (the contact rule decides);
- grab/s1/ellipsoid_pass_1.npz: 420 frames, no contact entry, the object slides sideways;
- grab/s1/ellipsoid_brief_1.npz: 180 frames (30 at 20 Hz, fewer than the 50 grasp frames),
  lifted at frame 60;
- grab/s2/*.npz: bad files (corrupt bytes, a missing mesh, 90 Hz, 19 frames at 20 Hz: under
  the 20-frame minimum of the released loader);
- tools/...: the object mesh (an ellipsoid, watertight) and the subject templates;
- expected.npz: per good file, `<name>_full` [T20, 117] (world frame), `<name>_window`
  [200, 117] (canonicalised), `<name>_meta` = [transition, start, length], `<name>_anchor`.

The 117-D frame: wrist = posed MANO joint 0; PCA copied; orientation 6D = first two rows of
rotmat(global_orient); 21 + 21 joint distances = signed distances (negative inside; brute-force
closest points, trimesh's sign) of the 21 joints (16 MANO joints + tips, OpenPose order) to the posed object; object
pose: R = rotmat(aa)^T (GRAB applies V @ rotmat(aa) + t), 6D of R, t.
"""
import os
import sys

import numpy as np
import scipy.spatial.transform as sst
import smplx
import torch
import trimesh

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from make_grab_fixtures import save, write_ply  # noqa: E402

OUT = os.path.join("crates", "data", "tests", "fixtures", "grab117")
MANO_DIR = os.path.join("crates", "mano", "tests", "fixtures")
TIPS = {"right": [745, 317, 444, 556, 673], "left": [745, 317, 445, 556, 673]}
ORDER = [0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20]
MESH = "tools/object_meshes/contact_meshes/ellipsoid.ply"
N, NG = 200, 50


def object_mesh():
    m = trimesh.creation.icosphere(subdivisions=2)
    m.apply_scale([0.04, 0.05, 0.06])
    return m


def templates(rng):
    out = {}
    for side, short in (("right", "r"), ("left", "l")):
        layer = smplx.create(os.path.join(MANO_DIR, f"MANO_{side.upper()}.pkl"), model_type="mano",
                             is_rhand=side == "right", use_pca=False, dtype=torch.float64)
        v = layer.v_template.numpy() + rng.normal(0, 0.002, (778, 3))
        out[short] = v.astype(np.float32)
    return out


def sequence(rng, t, lift_from, contact_from, name, intent, move):
    base = {"l": np.array([-0.12, -0.05, 0.85]), "r": np.array([0.12, -0.05, 0.85])}
    obj0 = np.array([0.0, 0.0, 0.8])
    s = np.linspace(0, 1, t)[:, None]
    obj_t = np.repeat(obj0[None], t, 0)
    k = np.arange(t)
    if move == "lift":
        obj_t[:, 2] += np.where(k >= lift_from, (k - lift_from) * 0.0005, 0.0)
    else:
        obj_t[:, 0] += np.where(k >= lift_from, (k - lift_from) * 0.0004, 0.0)
    aa = np.array([0.1, -0.2, 0.3]) + s * np.array([0.4, 0.1, -0.2])

    def hand(short):
        # Hands drift toward the object; joints end up on both sides of its surface.
        tr = base[short] * (1 - 0.6 * s) + obj0 * 0.6 * s + rng.normal(0, 0.002, (t, 3))
        return {
            "params": {
                "global_orient": (rng.normal(0, 0.4, 3) + 0.2 * s * rng.normal(0, 1, 3)).astype(np.float32),
                "hand_pose": (rng.normal(0, 0.6, 24) + 0.3 * s * rng.normal(0, 1, 24)).astype(np.float32),
                "transl": tr.astype(np.float32),
                "fullpose": rng.normal(0, 0.3, (t, 45)).astype(np.float32),
            },
            "vtemp": f"tools/subject_meshes/male/s1_{short}hand.ply",
        }

    seq = {
        "gender": "male",
        "sbj_id": "s1",
        "obj_name": name,
        "motion_intent": intent,
        "framerate": 120.0,
        "n_frames": t,
        "n_comps": 24,
        "body": {"params": {"transl": rng.normal(0, 1, (t, 3))}, "vtemp": "tools/subject_meshes/male/s1.ply"},
        "lhand": hand("l"),
        "rhand": hand("r"),
        "object": {"params": {"transl": obj_t, "global_orient": aa}, "object_mesh": MESH},
        "table": {"params": {"transl": np.zeros((t, 3)), "global_orient": np.zeros((t, 3))},
                  "object_mesh": "tools/object_meshes/contact_meshes/table.ply"},
    }
    if contact_from is not None:
        n_v = len(object_mesh().vertices)
        c = np.zeros((t, n_v), dtype=np.int32)
        c[contact_from:, :7] = 3
        c[contact_from - 6:contact_from, :6] = 2  # exactly 6 contacts: not enough
        seq["contact"] = {"object": c, "body": np.zeros((t, 4), dtype=np.int32)}
    return seq


def signed_distance(mesh, points):
    """Negative inside. The distance is brute force over all triangles: trimesh's
    proximity.closest_point (rtree candidates) missed the nearest triangle of a point 0.2 mm
    from this surface (0.2085 mm against 0.1883 mm). The sign is trimesh's (ray containment)."""
    tris = mesh.triangles
    out = np.empty(len(points))
    for i, q in enumerate(points):
        c = trimesh.triangles.closest_point(tris, np.repeat(q[None], len(tris), 0))
        out[i] = np.linalg.norm(c - q, axis=1).min()
    inside = trimesh.proximity.signed_distance(mesh, points) > 0
    return np.where(inside, -out, out)


def expected(seq, temps):
    t = seq["n_frames"]
    idx = np.arange(0, t, 6)
    out = np.zeros((len(idx), 117))
    mesh0 = object_mesh()
    obj = seq["object"]["params"]
    for k, i in enumerate(idx):
        r = sst.Rotation.from_rotvec(obj["global_orient"][i].astype(np.float64)).as_matrix()
        world_r = r.T
        out[k, 108:111] = obj["transl"][i]
        out[k, 111:117] = world_r[:2].reshape(6)
    for short, side, (pos, pca, ori, sdf) in (("l", "left", (0, 6, 30, 66)), ("r", "right", (3, 36, 60, 87))):
        p = seq[f"{short}hand"]["params"]
        layer = smplx.create(os.path.join(MANO_DIR, f"MANO_{side.upper()}.pkl"), model_type="mano",
                             is_rhand=side == "right", use_pca=True, num_pca_comps=24, flat_hand_mean=True,
                             v_template=torch.tensor(temps[short], dtype=torch.float64), dtype=torch.float64)
        o = layer(global_orient=torch.tensor(p["global_orient"][idx], dtype=torch.float64),
                  hand_pose=torch.tensor(p["hand_pose"][idx], dtype=torch.float64),
                  transl=torch.tensor(p["transl"][idx], dtype=torch.float64),
                  betas=torch.zeros(len(idx), 10, dtype=torch.float64))
        verts = o.vertices.detach().numpy()
        joints = o.joints.detach().numpy()
        for k, i in enumerate(idx):
            j21 = np.concatenate([joints[k], verts[k][TIPS[side]]])[ORDER]
            out[k, pos:pos + 3] = j21[0]
            out[k, pca:pca + 24] = p["hand_pose"][i]
            out[k, ori:ori + 6] = sst.Rotation.from_rotvec(p["global_orient"][i].astype(np.float64)).as_matrix()[:2].reshape(6)
            r = sst.Rotation.from_rotvec(obj["global_orient"][i].astype(np.float64)).as_matrix()
            posed = trimesh.Trimesh(mesh0.vertices @ r + obj["transl"][i], mesh0.faces, process=False)
            out[k, sdf:sdf + 21] = signed_distance(posed, j21)
    # The DiffH2O-lineage transition rule on the 20 Hz frames.
    ot = obj["transl"][idx]
    d = ot - ot[0]
    contacts = None
    if "contact" in seq:
        contacts = (seq["contact"]["object"][idx] != 0).sum(1)
    hit = [k for k in range(len(idx))
           if d[k, 2] > 0.01 or np.hypot(d[k, 0], d[k, 1]) > 0.01 or (contacts is not None and contacts[k] > 6)]
    tr = hit[0]
    start = tr - (NG - 1)
    rows = np.clip(start + np.arange(N), 0, len(idx) - 1)
    window = out[rows].copy()
    length = min(N, len(idx) - start)
    anchor = window[NG - 1, 108:111].copy()
    window[:, 0:3] -= anchor
    window[:, 3:6] -= anchor
    return out, window, np.array([tr, start, length], dtype=np.int64), anchor


def main():
    rng = np.random.default_rng(117)
    temps = templates(rng)
    mesh = object_mesh()
    write_ply(os.path.join(OUT, MESH), mesh.vertices.astype(np.float32), mesh.faces.tolist())
    for short in "lr":
        write_ply(os.path.join(OUT, "tools", "subject_meshes", "male", f"s1_{short}hand.ply"), temps[short])
    os.makedirs(os.path.join(OUT, "grab", "s1"), exist_ok=True)
    os.makedirs(os.path.join(OUT, "grab", "s2"), exist_ok=True)
    exp = {}
    cases = {
        "ellipsoid_lift_1": sequence(rng, 360, 240, 150, "ellipsoid", "lift", "lift"),
        "ellipsoid_pass_1": sequence(rng, 420, 300, None, "ellipsoid", "pass", "slide"),
        # 1.5 s: shorter than the 50 grasp frames, longer than the loader's 20-frame minimum;
        # the window repeats frame 0 before the source starts.
        "ellipsoid_brief_1": sequence(rng, 180, 60, None, "ellipsoid", "lift", "lift"),
    }
    for name, seq in cases.items():
        save(os.path.join(OUT, "grab", "s1", f"{name}.npz"), seq)
        full, window, meta, anchor = expected(seq, temps)
        exp[f"{name}_full"] = full
        exp[f"{name}_window"] = window
        exp[f"{name}_meta"] = meta
        exp[f"{name}_anchor"] = anchor
        print(name, "transition", meta, "sdf range", full[:, 66:108].min(), full[:, 66:108].max())
    np.savez(os.path.join(OUT, "expected.npz"), **exp)

    # Bad files next to good ones: preprocessing a directory must report these and keep the rest.
    with open(os.path.join(OUT, "grab", "s2", "corrupt_lift_1.npz"), "wb") as f:
        f.write(b"PK\x03\x04 this is not a zip archive")
    s = sequence(np.random.default_rng(1), 300, 200, None, "ghost", "lift", "lift")
    s["object"]["object_mesh"] = "tools/object_meshes/contact_meshes/ghost.ply"
    save(os.path.join(OUT, "grab", "s2", "ghost_lift_1.npz"), s)
    s = sequence(np.random.default_rng(2), 120, 60, None, "ellipsoid", "lift", "lift")
    s["framerate"] = 90.0
    save(os.path.join(OUT, "grab", "s2", "ellipsoid_rate_1.npz"), s)
    # 114 frames at 120 Hz: 19 at 20 Hz, one under the 20-frame minimum.
    s = sequence(np.random.default_rng(3), 114, 60, None, "ellipsoid", "lift", "lift")
    save(os.path.join(OUT, "grab", "s2", "ellipsoid_short_1.npz"), s)


if __name__ == "__main__":
    main()
