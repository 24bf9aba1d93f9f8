#!/usr/bin/env python3
"""Writes the reference fixtures of flowhoi-hoi-repr (run from the repository root).

    pip install numpy scipy trimesh rtree
    python3 scripts/make_hoi_repr_fixtures.py

Outputs, under crates/hoi-repr/tests/fixtures/:
  bps_basis_seed13.npy   the BPS basis of bps.generate_random_basis(n_points=1024, radius=0.15,
                         random_seed=13), float64, computed with numpy's legacy RandomState by
                         the same steps (normal directions, normalised, times radius * u**(1/3)).
  numpy_rng_seed13.npz   raw legacy RandomState(13) draws: 8 normals, then 8 uniforms.
  sdf_trimesh.npz        a 5120-face closed bumpy sphere, a pose, 21 x 200 query points and
                         trimesh.proximity.signed_distance on them (trimesh: positive inside).

Python is needed only to regenerate these files, never to build or test.
"""
import os

import numpy as np
import trimesh

OUT = os.path.join("crates", "hoi-repr", "tests", "fixtures")


def bps_basis(n_points, radius, seed):
    rs = np.random.RandomState(seed)
    x = rs.normal(size=[n_points, 3])
    norms = np.sqrt(np.sum(np.square(x), axis=1)).reshape([-1, 1])
    unit = x / norms
    u = np.power(rs.uniform(size=[n_points, 1]), 1.0 / 3)
    return radius * unit * u


def bumpy_sphere():
    ico = trimesh.creation.icosphere(subdivisions=4, radius=1.0)  # 2562 vertices, 5120 faces
    v = ico.vertices
    r = 0.06 * (1.0 + 0.25 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1]) + 0.1 * v[:, 2] ** 2)
    verts = (v * r[:, None]).astype(np.float32)
    mesh = trimesh.Trimesh(verts, ico.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    return mesh


def rot_z_y(a, b):
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    return (rz @ ry).astype(np.float32)


def main():
    os.makedirs(OUT, exist_ok=True)
    np.save(os.path.join(OUT, "bps_basis_seed13.npy"), bps_basis(1024, 0.15, 13))

    rs = np.random.RandomState(13)
    normals = rs.normal(size=8)
    uniforms = rs.uniform(size=8)
    np.savez(os.path.join(OUT, "numpy_rng_seed13.npz"), normals=normals, uniforms=uniforms)

    mesh = bumpy_sphere()
    rot = rot_z_y(0.7, -0.4)  # world_r_obj, column-vector convention
    trans = np.array([0.3, -0.1, 0.8], dtype=np.float32)
    world = trimesh.Trimesh(mesh.vertices @ rot.T + trans, mesh.faces, process=False)
    rng = np.random.default_rng(7)
    # 21 joints x 200 frames: a cloud from deep inside to 10 cm outside the surface.
    dirs = rng.normal(size=(4200, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radii = rng.uniform(0.01, 0.16, size=(4200, 1))
    pts = (dirs * radii) @ rot.T + trans
    pts = pts.astype(np.float32)
    sd = trimesh.proximity.signed_distance(world, pts.astype(np.float64))
    np.savez(
        os.path.join(OUT, "sdf_trimesh.npz"),
        vertices=mesh.vertices.astype(np.float32),
        faces=mesh.faces.astype(np.float32),  # float so the float-only reader takes it
        world_r_obj=rot,
        world_t_obj=trans,
        points=pts,
        trimesh_signed_distance=sd,
    )
    print("inside fraction", float(np.mean(sd > 0)))


if __name__ == "__main__":
    main()
