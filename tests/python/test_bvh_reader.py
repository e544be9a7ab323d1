"""Inputs the BVH fuzzer (native/fuzz/fuzz_bvh.py) found, kept as regression tests, and a short
fuzz run over the seed corpus."""

import pathlib

import pytest

from training.data.bvh import BvhError, parse_bvh

REPO = pathlib.Path(__file__).resolve().parents[2]


def test_offset_before_any_joint_is_a_clear_error(tmp_path):
    path = tmp_path / "offset_first.bvh"
    path.write_text("HIERARCHY\nOFFSET 0 0 0\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n}\n"
                    "MOTION\nFrames: 1\nFrame Time: 0.05\n0 0 0\n")  # fmt: skip
    with pytest.raises(BvhError, match=r"offset_first\.bvh:2: OFFSET before any ROOT or JOINT"):
        parse_bvh(path)


def test_seed_corpus_parses_and_a_short_fuzz_run_finds_nothing(tmp_path):
    import sys

    sys.path.insert(0, str(REPO / "native" / "fuzz"))
    import fuzz_bvh

    for seed in sorted((REPO / "native" / "fuzz" / "corpus" / "bvh").glob("*.bvh")):
        parse_bvh(seed)
    assert fuzz_bvh.main(["--seconds", "3", "--seed", "7", "--out", str(tmp_path)]) == 0
