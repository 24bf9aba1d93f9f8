#!/usr/bin/env python3
"""Reference values of flowhoi-metrics' physical metrics, computed with numpy and trimesh.

    pip install numpy trimesh rtree manifold3d
    python3 scripts/make_metrics_fixtures.py     # from the repository root

Writes crates/metrics/tests/fixtures/physical_trimesh.npz: an object (a 4 cm box, 12 triangles
split finer so distances are not all at vertices) and three closed "hand" meshes (icospheres)
posed against it: penetrating, near contact (3 mm gap), no contact; for each, the paper's
IV_t (cm^3, exact mesh boolean through manifold3d), ID_t (cm), CR_t (delta = 5 mm) and IVU_t (cm),
with signed distances from trimesh.proximity.signed_distance (sign flipped: negative inside).
Python is needed only to regenerate the file.
"""
import os

import numpy as np
import trimesh

OUT = os.path.join("crates", "metrics", "tests", "fixtures")
DELTA = 0.005


def main():
    os.makedirs(OUT, exist_ok=True)
    obj = trimesh.creation.box((0.04, 0.04, 0.04)).subdivide().subdivide()
    # Everything is rounded to float32 first (what the Rust side reads), then evaluated in f64.
    obj = trimesh.Trimesh(obj.vertices.astype(np.float32).astype(np.float64), obj.faces, process=False)
    rot = trimesh.transformations.rotation_matrix(0.3, [0.2, 1.0, 0.1])[:3, :3].astype(np.float32).astype(np.float64)
    t = np.array([0.1, -0.05, 0.3], dtype=np.float32).astype(np.float64)
    world = trimesh.Trimesh(obj.vertices @ rot.T + t, obj.faces, process=False)
    out = {"object_vertices": obj.vertices.astype(np.float32), "object_faces": obj.faces.astype(np.float64),
           "world_r_obj": rot.astype(np.float32), "world_t_obj": t.astype(np.float32)}
    # Sphere centres in the object frame: penetrating, 3 mm gap, far away. Off-axis so that no
    # vertex sits exactly at the 5 mm contact threshold (a tie would decide CR by rounding).
    cases = [("penetrating", np.array([0.0247, 0.0053, 0.0011])), ("near", np.array([0.0381, 0.0007, 0.0013])),
             ("apart", np.array([0.2, 0.0, 0.0]))]
    for i, (name, c_obj) in enumerate(cases):
        hand = trimesh.creation.icosphere(subdivisions=3, radius=0.015)
        verts = (hand.vertices + c_obj) @ rot.T + t
        h = trimesh.Trimesh(verts.astype(np.float32).astype(np.float64), hand.faces, process=False)
        d = -trimesh.proximity.signed_distance(world, h.vertices)
        assert np.min(np.abs(d - DELTA)) > 1e-6, "a vertex at the contact threshold"
        inter = trimesh.boolean.intersection([h, world]) if name == "penetrating" else None
        iv = inter.volume * 1e6 if inter is not None and len(inter.faces) else 0.0
        pen = -d[d < 0]
        idv = pen.mean() * 100 if len(pen) else 0.0
        cr = float(np.mean(d <= DELTA))
        ivu = iv / (cr * h.area * 1e4) if cr > 0 else -1.0
        out[f"case{i}/hand_vertices"] = h.vertices.astype(np.float32)
        out[f"case{i}/hand_faces"] = h.faces.astype(np.float64)
        out[f"case{i}/expected"] = np.array([iv, idv, cr, ivu, h.area])
        print(name, dict(iv_cm3=iv, id_cm=idv, cr=cr, ivu_cm=ivu))
    np.savez(os.path.join(OUT, "physical_trimesh.npz"), **out)


if __name__ == "__main__":
    main()
