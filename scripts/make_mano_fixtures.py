#!/usr/bin/env python3
"""Writes the MANO-format test models and smplx reference outputs of flowhoi-mano.

    pip install numpy scipy torch smplx chumpy-fixed
    cargo run -p flowhoi-mano --example export_embedded_hand   # target/embedded_hand/*.npz
    python3 scripts/make_mano_fixtures.py        # from the repository root

The models are not MANO (MANO may not be redistributed): the embedded hand's template (plus
2 mm of noise), skinning weights, joint regressor and closed topology, with random blend
shapes and a random pose PCA basis and mean, so that the same PCA coefficients pose a hand
centimetres away from the embedded hand's. They are pickled
the way the official MANO_RIGHT.pkl / MANO_LEFT.pkl are (what public loaders document of them):
  - a dict of the 13 official keys (hands_components, f, J_regressor, kintree_table, J,
    bs_style, hands_coeffs, weights, posedirs, hands_mean, v_template, shapedirs, bs_type);
  - `shapedirs` a chumpy.reordering.Select, `Ch(x)[:, :, :10]` over a chumpy.ch.Ch whose `x`
    has 20 shape components (idxs of shape (23340,), preferred_shape (778, 3, 10));
  - `J_regressor` a scipy.sparse.csc.csc_matrix, `bs_style`/`bs_type` strings, every other key
    a plain ndarray, `kintree_table[0]` starting with 4294967295;
  - a Python-2-style protocol-2 pickle: GLOBAL opcodes (never STACK_GLOBAL), str and bytes as
    Python 2 `str` (SHORT_BINSTRING / BINSTRING, read back as latin-1), and exactly the seven
    globals numpy.core.multiarray._reconstruct, numpy.ndarray, numpy.dtype, __builtin__.set
    (chumpy's dirty-vars set), chumpy.ch.Ch, chumpy.reordering.Select and
    scipy.sparse.csc.csc_matrix (checked below).
Files:
  MANO_RIGHT.pkl  float64, like the official file;
  MANO_LEFT.pkl   the same structure in float32;
  mano_right.npz  the right model with the same keys, dense J_regressor (converter layout).
expected.npz holds, for each case, the inputs and what smplx 0.1.28 (float64) computes:
vertices, the 16 joints, and the 21 manopth/OpenPose joints (tips [745, 317, 444, 556, 673],
left middle tip 445, reordered with [0,13,14,15,16,1,2,3,17,4,5,6,18,10,11,12,19,7,8,9,20]).
  case{i}/...   flowhoi's own pose kinds (PCA n through hands_components, or axis-angle);
  smplx{i}/...  smplx's keyword arguments as a user passes them (meta = side, use_pca,
                num_pca_comps, flat_hand_mean), hand_pose as given to smplx: the mapping test.
The left hand is loaded the way smplx loads it by default (no shapedirs fix).
Python is needed only to regenerate these files.
"""
import io
import os
import pickle
import pickletools
import struct

import numpy as np
import scipy.sparse
import torch
import smplx
import chumpy as ch

OUT = os.path.join("crates", "mano", "tests", "fixtures")
# The embedded hand's arrays: cargo run -p flowhoi-mano --example export_embedded_hand
EMBEDDED = os.path.join("target", "embedded_hand")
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


def random_model(rng, dtype, side):
    # A hand's shape and topology, so that the posed mesh closes at the wrist as MANO's does
    # (the metrics need a watertight hand): the embedded hand's template (moved by 2 mm of
    # noise), skinning weights, joint regressor and faces. Blend shapes, the pose PCA basis
    # and its mean are random, so poses decode centimetres away from the embedded hand's.
    emb = np.load(os.path.join(EMBEDDED, f"embedded_{side}.npz"))
    v_template = emb["v_template"].astype(np.float64) + rng.normal(0.0, 0.002, size=(V, 3))
    shapedirs = rng.normal(0.0, 0.002, size=(V, 3, 10))
    posedirs = rng.normal(0.0, 0.002, size=(V, 3, 135))
    weights = emb["weights"].astype(np.float64)
    jreg = emb["J_regressor"].astype(np.float64)
    faces = emb["f"].astype(np.uint32)
    q, _ = np.linalg.qr(rng.normal(size=(45, 45)))
    hands_components = q.T * rng.uniform(0.3, 1.5, size=(45, 1))
    hands_mean = rng.normal(0.0, 0.2, size=45)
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


OFFICIAL_GLOBALS = {
    "numpy.core.multiarray _reconstruct", "numpy ndarray", "numpy dtype", "__builtin__ set",
    "chumpy.ch Ch", "chumpy.reordering Select", "scipy.sparse.csc csc_matrix",
}


def as_official_pickle(m, rng):
    jreg = scipy.sparse.csc_matrix(m["J_regressor"])
    # The official shapedirs: a Select of the first 10 of 20 shape components.
    extra = rng.normal(0.0, 0.002, size=m["shapedirs"].shape).astype(m["shapedirs"].dtype)
    x20 = np.concatenate([m["shapedirs"], extra], axis=2)
    shapedirs = ch.array(x20)[:, :, :10]
    assert type(shapedirs).__module__ + "." + type(shapedirs).__name__ == "chumpy.reordering.Select"
    assert shapedirs.idxs.shape == (23340,) and tuple(shapedirs.preferred_shape) == (778, 3, 10)
    d = {
        "hands_components": m["hands_components"],
        "f": m["f"],
        "J_regressor": jreg,
        "kintree_table": m["kintree_table"],
        "J": m["J_regressor"] @ m["v_template"],
        "bs_style": "lbs",
        "hands_coeffs": np.zeros((4, 45), dtype=m["hands_mean"].dtype),
        "weights": m["weights"],
        "posedirs": m["posedirs"],
        "hands_mean": m["hands_mean"],
        "v_template": m["v_template"],
        "shapedirs": shapedirs,
        "bs_type": "lrotmin",
    }
    data = py2_pickle(d)
    found, ops = set(), set()
    for op, arg, _ in pickletools.genops(data):
        ops.add(op.name)
        if op.name == "GLOBAL":
            found.add(arg)
    assert "STACK_GLOBAL" not in ops, "protocol 2 pickles name globals with GLOBAL"
    assert found == OFFICIAL_GLOBALS, found ^ OFFICIAL_GLOBALS
    return data


def chumpy_samples():
    """Small chumpy objects for the evaluator's own tests: Selects (a slice, a fancy index, a
    Select of a Select) with their numpy values, and an op chumpy evaluates that flowhoi does
    not (`Ch + 1`, a chumpy.ch_ops.add), which must be a typed error naming the class."""
    x = np.arange(24.0).reshape(2, 3, 4)
    c = ch.array(x)
    d = {
        "ch": c,
        "slice": c[:, :, :2],
        "fancy": c[1, [2, 0], 1:],
        "nested": c[:, 1:, :][0, :, ::2],
        "add": c + 1.0,
    }
    expected = {k: np.asarray(v).copy() for k, v in d.items() if k != "add"}
    return py2_pickle(d), expected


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
    models = {"right": random_model(rng, np.float64, "right"), "left": random_model(rng, np.float32, "left")}
    for side, m in models.items():
        with open(os.path.join(OUT, f"MANO_{side.upper()}.pkl"), "wb") as f:
            f.write(as_official_pickle(m, rng))
    np.savez(os.path.join(OUT, "mano_right.npz"), **{k: v.astype(np.float32) if v.dtype == np.float64 else v for k, v in models["right"].items()})

    data, values = chumpy_samples()
    with open(os.path.join(OUT, "chumpy_small.pkl"), "wb") as f:
        f.write(data)
    np.savez(os.path.join(OUT, "chumpy_small_expected.npz"), **values)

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
    # smplx's keyword arguments as users pass them; num_pca_comps=45 with use_pca=True is
    # axis-angle in smplx (it switches PCA off at 45).
    smplx_specs = [  # (side, use_pca, num_pca_comps, flat)
        ("right", True, 45, False), ("left", True, 45, True), ("right", True, 6, False),
        ("left", True, 12, True), ("right", False, 6, True), ("left", False, 45, False),
    ]
    for i, (side, use_pca, n, flat) in enumerate(smplx_specs):
        betas = rng.normal(0.0, 1.0, size=10)
        orient = rng.normal(0.0, 0.8, size=3)
        transl = rng.normal(0.0, 0.3, size=3)
        pca = use_pca and n < 45
        hand_pose = rng.normal(0.0, 0.8 if pca else 0.4, size=n if pca else 45)
        layer = smplx.create(
            os.path.join(OUT, f"MANO_{side.upper()}.pkl"), model_type="mano", is_rhand=(side == "right"),
            use_pca=use_pca, num_pca_comps=n, flat_hand_mean=flat, dtype=torch.float64,
        )
        assert layer.use_pca == pca
        t = lambda a: torch.tensor(np.asarray(a, dtype=np.float64)[None])
        out = layer(betas=t(betas), global_orient=t(orient), hand_pose=t(hand_pose), transl=t(transl))
        verts = out.vertices[0].detach().numpy()
        joints = out.joints[0, :16].detach().numpy()
        p = f"smplx{i}/"
        cases[p + "meta"] = np.array([0 if side == "left" else 1, int(use_pca), n, int(flat)], dtype=np.float64)
        cases[p + "betas"] = betas
        cases[p + "global_orient"] = orient
        cases[p + "transl"] = transl
        cases[p + "hand_pose"] = hand_pose
        cases[p + "vertices"] = verts
        cases[p + "joints"] = joints
    np.savez(os.path.join(OUT, "expected.npz"), **cases)
    print("wrote", len(specs), "cases and", len(smplx_specs), "smplx keyword cases")


if __name__ == "__main__":
    main()
