#!/usr/bin/env python3
"""Writes hostile-but-valid checkpoint fixtures for flowhoi-flow (run from the repository root).

    pip install torch
    python3 scripts/make_hostile_fixtures.py

  expanded.pt   torch.save of a state dict whose one tensor is `torch.zeros(1).expand(10**9)`:
                one float of storage viewed with stride 0 as a billion values. torch writes such
                a view as it is (storage + shape + stride), so a reader that gathers the view
                into a dense buffer allocates 4 GB from a file of about a kilobyte.
  forged_size.npz  (crates/data/tests/fixtures/hostile) a deflated `motion.npy` of 936 bytes
                whose local and central headers are patched to declare 2**32 - 1 bytes: a
                reader that preallocates the declared size asks for 4 GB; deflate cannot expand
                a 60-byte stream that far, so the header is forged.
Python is needed only to regenerate these files.
"""
import os
import struct
import zipfile

import torch

OUT = os.path.join("crates", "flow", "tests", "fixtures", "hostile")


def main():
    os.makedirs(OUT, exist_ok=True)
    t = torch.zeros(1).expand(10**9)
    assert t.stride() == (0,)
    torch.save({"model": {"weight": t}}, os.path.join(OUT, "expanded.pt"))

    data_out = os.path.join("crates", "data", "tests", "fixtures", "hostile")
    os.makedirs(data_out, exist_ok=True)
    path = os.path.join(data_out, "forged_size.npz")
    header = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 117), }"
    header += " " * (63 - (10 + len(header)) % 64) + "\n"
    npy = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode()
    npy += bytes(2 * 117 * 4)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("motion.npy", npy)
    b = bytearray(open(path, "rb").read())
    local = b.find(b"PK\x03\x04")
    central = b.find(b"PK\x01\x02")
    b[local + 22:local + 26] = struct.pack("<I", 0xFFFFFFFE)
    b[central + 24:central + 28] = struct.pack("<I", 0xFFFFFFFE)
    with open(path, "wb") as f:
        f.write(b)


if __name__ == "__main__":
    main()
