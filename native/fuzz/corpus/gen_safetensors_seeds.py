"""Writes the seed inputs for fuzz_safetensors into corpus/safetensors/.

Seeds are tiny on purpose: a few valid files (each dtype, metadata, an empty tensor, an odd
data offset) and a few near misses, so the fuzzer starts next to every validation branch.
Run: python native/fuzz/corpus/gen_safetensors_seeds.py
"""

import json
import pathlib
import struct


def pack(header, data=b"", pad=0):
    text = header if isinstance(header, str) else json.dumps(header, separators=(",", ":"))
    raw = text.encode() + b" " * pad
    return struct.pack("<Q", len(raw)) + raw + data


def entry(dtype, shape, begin, end):
    return {"dtype": dtype, "shape": shape, "data_offsets": [begin, end]}


SEEDS = {
    "valid_f32": pack({"w": entry("F32", [2, 2], 0, 16)}, struct.pack("<4f", 1, -2, 0.5, 3e38)),
    "valid_f16_specials": pack({"h": entry("F16", [6], 0, 12)},
                               struct.pack("<6H", 0x3C00, 0x0001, 0x03FF, 0x7BFF, 0x7C00, 0xFE00)),
    "valid_bf16_meta": pack({"__metadata__": {"format": "pt"}, "b": entry("BF16", [1, 2], 0, 4)},
                            struct.pack("<2H", 0x3F80, 0xFF80)),
    "valid_mixed_unaligned": pack({"a": entry("F16", [1], 0, 2), "e": entry("F32", [0, 3], 2, 2),
                                   "s": entry("F32", [], 2, 6)}, b"\x00\x3c" + struct.pack("<f", 7),
                                  pad=1),
    "valid_empty_header": pack("{}"),
    "bad_short": b"\x02\x00\x00",
    "bad_header_len": struct.pack("<Q", 1 << 40) + b"{}",
    "bad_json": pack('{"w":{"dtype":"F32",'),
    "bad_dtype": pack({"i": entry("I64", [1], 0, 8)}, bytes(8)),
    "bad_shape": pack({"w": entry("F32", [2, -1], 0, 8)}, bytes(8)),
    "bad_overflow": pack({"w": entry("F16", [1 << 32, 1 << 32], 0, 0)}),
    "bad_truncated": pack({"w": entry("F32", [4], 0, 16)}, bytes(10)),
    "bad_overlap": pack({"a": entry("F32", [2], 0, 8), "b": entry("F32", [2], 4, 12)}, bytes(12)),
    "bad_metadata": pack({"__metadata__": {"epoch": 3}}),
}


def main():
    out = pathlib.Path(__file__).resolve().parent / "safetensors"
    out.mkdir(exist_ok=True)
    for name, blob in SEEDS.items():
        (out / name).write_bytes(blob)


if __name__ == "__main__":
    main()
