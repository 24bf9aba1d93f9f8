#!/usr/bin/env python3
"""Writes the MANO-format test models and smplx reference outputs of flowhoi-mano.

    pip install numpy scipy torch smplx chumpy-fixed
    python3 scripts/make_mano_fixtures.py        # from the repository root

The models are random but plausible arrays (not MANO: MANO may not be redistributed) in the
structure of the official files:
  MANO_RIGHT.pkl  float64, Python-2-style protocol-2 pickle (latin-1 strings via BINSTRING,
                  numpy.core.multiarray._reconstruct, chumpy.ch.Ch for shapedirs,
                  scipy.sparse.csc.csc_matrix for J_regressor), like the official file;
  MANO_LEFT.pkl   the same structure in float32;
  mano_right.npz  the right model with the same keys, dense J_regressor (converter layout).
expected.npz holds, for each case, the inputs and what smplx 0.1.28 (float64) computes:
vertices, the 16 joints, and the 21 manopth/OpenPose joints (tips [745, 317, 444, 556, 673],
left middle tip 445, reordered with [0,13,14,15,16,1,2,3,17,4,5,6,18,10,11,12,19,7,8,9,20]).
Python is needed only to regenerate these files.
"""
import io
import os
import pickle
import struct

import numpy as np
import scipy.sparse
import torch
import smplx
import chumpy as ch

OUT = os.path.join("crates", "mano", "tests", "fixtures")
V, J = 778, 16
PARENTS = [4294967295, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
TIPS = {"right": [745, 317, 444, 556, 673], "left": [745, 317, 445, 556, 673]}
ORDER = [0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20]


class Py2Pickler(pickle._Pickler):
    """Writes str and bytes as Python 2 `str` (SHORT_BINSTRING / BINSTRING), as the official
    MANO files (written by Python 2 cPickle) have them."""

    def _py2str(self, data):
        n = len(data)
        if n < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([n]) + data)
        else:
            self.write(pickle.BINSTRING + struct.pack("<i", n) + data)

    def save_bytes(self, obj):
        self._py2str(obj)
        self.memoize(obj)

    def save_str(self, obj):
        if obj.isascii():
            self._py2str(obj.encode("latin1"))
            self.memoize(obj)
        else:
            super().save_str(obj)

    dispatch = dict(pickle._Pickler.dispatch)
    dispatch[bytes] = save_bytes
    dispatch[str] = save_str


def py2_pickle(obj):
    buf = io.BytesIO()
    Py2Pickler(buf, protocol=2).dump(obj)
    data = buf.getvalue()
    # Module paths as Python 2-era numpy/scipy wrote them.
    data = data.replace(b"cnumpy._core.multiarray\n", b"cnumpy.core.multiarray\n")
    data = data.replace(b"cscipy.sparse._csc\n", b"cscipy.sparse.csc\n")
    return data


def random_model(rng, dtype):
    v_template = rng.normal(0.0, 0.03, size=(V, 3)) + np.array([0.05, 0.0, 0.0])
    shapedirs = rng.normal(0.0, 0.002, size=(V, 3, 10))
    posedirs = rng.normal(0.0, 0.002, size=(V, 3, 135))
    weights = np.zeros((V, J))
    for v in range(V):
        k = rng.integers(1, 5)
        js = rng.choice(J, size=k, replace=False)
        weights[v, js] = rng.dirichlet(np.ones(k))
    jreg = np.zeros((J, V))
    for j in range(J):
        vs = rng.choice(V, size=8, replace=False)
        jreg[j, vs] = rng.dirichlet(np.ones(8))
    q, _ = np.linalg.qr(rng.normal(size=(45, 45)))
    hands_components = q.T * rng.uniform(0.3, 1.5, size=(45, 1))
    hands_mean = rng.normal(0.0, 0.2, size=45)
    faces = np.stack([rng.choice(V, size=3, replace=False) for _ in range(1538)]).astype(np.uint32)
    kintree = np.array([PARENTS, list(range(J))], dtype=np.int64)
    cast = lambda a: a.astype(dtype)
    return {
        "v_template": cast(v_template),
        "shapedirs": cast(shapedirs),
        "posedirs": cast(posedirs),
        "weights": cast(weights),
        "J_regressor": cast(jreg),
        "hands_components": cast(hands_components),
        "hands_mean": cast(hands_mean),
        "f": faces,
        "kintree_table": kintree,
    }


def as_official_pickle(m):
    jreg = scipy.sparse.csc_matrix(m["J_regressor"])
    d = {
        "J_regressor": jreg,
        "shapedirs": ch.array(m["shapedirs"]),
        "posedirs": m["posedirs"],
        "v_template": m["v_template"],
        "weights": m["weights"],
        "f": m["f"],
        "kintree_table": m["kintree_table"],
        "hands_components": m["hands_components"],
        "hands_mean": m["hands_mean"],
        "hands_coeffs": np.zeros((4, 45), dtype=m["hands_mean"].dtype),
        "J": m["J_regressor"] @ m["v_template"],
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }
    return py2_pickle(d)


def smplx_forward(model_dir, side, n_pca, flat, betas, orient, transl, coeffs):
    use_pca = n_pca in (15, 24)
    layer = smplx.create(
        os.path.join(model_dir, f"MANO_{side.upper()}.pkl"), model_type="mano", is_rhand=(side == "right"), use_pca=use_pca,
        num_pca_comps=n_pca if use_pca else 45, flat_hand_mean=flat, dtype=torch.float64,
    )
    if n_pca == 45:
        # smplx takes 45 "PCA" coefficients as axis-angle; expand them explicitly.
        comps = np.asarray(layer.np_hand_components, dtype=np.float64)
        hand_pose = coeffs @ comps
    else:
        hand_pose = coeffs
    t = lambda a: torch.tensor(np.asarray(a, dtype=np.float64)[None])
    out = layer(betas=t(betas), global_orient=t(orient), hand_pose=t(hand_pose), transl=t(transl))
    verts = out.vertices[0].detach().numpy()
    joints = out.joints[0, :16].detach().numpy()
    tips = verts[TIPS[side]]
    joints21 = np.concatenate([joints, tips])[ORDER]
    return verts, joints, joints21


def main():
    os.makedirs(OUT, exist_ok=True)
    rng = np.random.default_rng(20261213)
    models = {"right": random_model(rng, np.float64), "left": random_model(rng, np.float32)}
    for side, m in models.items():
        with open(os.path.join(OUT, f"MANO_{side.upper()}.pkl"), "wb") as f:
            f.write(as_official_pickle(m))
    np.savez(os.path.join(OUT, "mano_right.npz"), **{k: v.astype(np.float32) if v.dtype == np.float64 else v for k, v in models["right"].items()})

    # Check the pickles load the way smplx loads the official ones.
    for side in models:
        with open(os.path.join(OUT, f"MANO_{side.upper()}.pkl"), "rb") as f:
            d = pickle.load(f, encoding="latin1")
        assert np.array_equal(np.asarray(d["shapedirs"]), models[side]["shapedirs"])

    cases = {}
    specs = [  # (side, n_pca, flat)
        ("right", 24, True), ("right", 15, False), ("right", 45, False), ("right", 0, True),
        ("left", 24, True), ("left", 15, False), ("left", 45, True), ("left", 0, False),
    ]
    for i, (side, n_pca, flat) in enumerate(specs):
        betas = rng.normal(0.0, 1.0, size=10)
        orient = rng.normal(0.0, 0.8, size=3)
        transl = rng.normal(0.0, 0.3, size=3)
        coeffs = rng.normal(0.0, 0.8, size=n_pca if n_pca else 45)
        verts, joints, joints21 = smplx_forward(OUT, side, n_pca, flat, betas, orient, transl, coeffs)
        p = f"case{i}/"
        cases[p + "meta"] = np.array([0 if side == "left" else 1, n_pca, int(flat)], dtype=np.float64)
        cases[p + "betas"] = betas
        cases[p + "global_orient"] = orient
        cases[p + "transl"] = transl
        cases[p + "pose"] = coeffs
        cases[p + "vertices"] = verts
        cases[p + "joints"] = joints
        cases[p + "joints21"] = joints21
    np.savez(os.path.join(OUT, "expected.npz"), **cases)
    print("wrote", len(specs), "cases")


if __name__ == "__main__":
    main()
