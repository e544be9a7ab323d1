"""Writes the seed inputs for fuzz_npy into corpus/npy/: valid files of each version and dtype,
and near misses of every header check (written by hand, so numpy is not needed).
Run: python native/fuzz/corpus/gen_npy_seeds.py
"""

import pathlib
import struct


def npy(header, data=b"", version=1):
    text = header.encode()
    pre = 10 if version == 1 else 12
    pad = (-(pre + len(text) + 1)) % 64
    text += b" " * pad + b"\n"
    length = struct.pack("<H", len(text)) if version == 1 else struct.pack("<I", len(text))
    return b"\x93NUMPY" + bytes([version, 0]) + length + text + data


def head(descr, shape, fortran="False"):
    return f"{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {shape}, }}"


SEEDS = {
    "valid_f4_2d": npy(head("<f4", "(2, 3)"), struct.pack("<6f", 0, 1, -2, 3.5, 1e30, -0.0)),
    "valid_f8_1d": npy(head("<f8", "(2,)"), struct.pack("<2d", 1.5, float("nan"))),
    "valid_scalar": npy(head("<f8", "()"), struct.pack("<d", 7)),
    "valid_empty": npy(head("<f4", "(0, 22, 3)")),
    "valid_v2": npy(head("<f4", "(1,)"), struct.pack("<f", 2), version=2),
    "valid_v3_long": npy(head("<f4", "(1L, 1L)"), struct.pack("<f", 2), version=3),
    "bad_magic": b"\x93NUMPX\x01\x00\x00\x00",
    "bad_version": npy(head("<f4", "(1,)"), bytes(4), version=9),
    "bad_dtype": npy(head("<i8", "(1,)"), bytes(8)),
    "bad_fortran": npy(head("<f4", "(1,)", "True"), bytes(4)),
    "bad_shape_overflow": npy(head("<f4", "(9223372036854775807, 9223372036854775807)")),
    "bad_truncated": npy(head("<f4", "(4,)"), bytes(10)),
    "bad_header_len": b"\x93NUMPY\x02\x00" + struct.pack("<I", 1 << 31) + b"{",
    "bad_unterminated": npy("{'descr': '<f4"),
}


def main():
    out = pathlib.Path(__file__).resolve().parent / "npy"
    out.mkdir(exist_ok=True)
    for name, data in SEEDS.items():
        (out / name).write_bytes(data)


if __name__ == "__main__":
    main()
