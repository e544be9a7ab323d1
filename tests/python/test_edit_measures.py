"""The measuring tools behind the edit-effect report (training/eval/edit_effects.py,
training/eval/compositions.py, training/eval/png.py), on synthetic inputs with known answers."""

import struct
import zlib

import numpy as np

from training.eval import compositions, edit_effects, png


def test_circular_lag_recovers_a_known_shift():
    rng = np.random.default_rng(0)
    a = np.convolve(rng.random(128), np.ones(9) / 9, "same")
    for k in (0, 5, 30, -17, 63):
        assert edit_effects.circular_lag(a, np.roll(a, k)) == k


def test_activity_sees_only_motion_relative_to_the_pelvis():
    t = np.arange(100) / 20.0
    joints = np.zeros((100, 22, 3), np.float32)
    joints[:, :, 2] = t[:, None]  # the whole body glides forward: no local motion
    assert np.allclose(edit_effects.activity(joints), 0, atol=1e-6)
    joints[40:60, 21, 1] += np.sin(np.linspace(0, 4 * np.pi, 20)) * 0.2  # the right wrist waves
    act = edit_effects.activity(joints, edit_effects.RIGHT_ARM)
    mask = edit_effects.active(act)
    assert mask[45:55].all() and not mask[:30].any() and not mask[70:].any()


def test_iou():
    a = np.zeros(10, bool)
    b = np.zeros(10, bool)
    a[2:6] = True
    b[4:8] = True
    assert edit_effects.iou(a, b) == 2 / 6
    assert edit_effects.iou(a, a) == 1.0


def test_segment_verbs_finds_the_verb_of_every_clause():
    c = "A person raises both arms over the head, then runs straight ahead, and then raises the right hand."
    words = ["a", "person", "raises", "both", "arms", "over", "the", "head", ",", "then", "runs"]
    idx = compositions.segment_verbs(c)
    assert [words[i] for i in idx[:2]] == ["raises", "runs"]
    assert idx[2] == 16
    assert compositions.segment_verbs("Someone hums, then sits.") == [None, None]


def test_root_peak_counting():
    x = np.concatenate([np.hanning(20)] * 3)
    assert compositions.peaks_1d(x, 0.3) == 3
    assert compositions.peaks_1d(np.ones(30), 0.3) == 0


def test_png_writer_round_trips_pixels(tmp_path):
    rgb = (np.arange(4 * 5 * 3).reshape(4, 5, 3) * 3 % 256).astype(np.uint8)
    path = tmp_path / "x.png"
    png.write_png(path, rgb)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", data[16:24])
    assert (w, h) == (5, 4)
    idat = data.index(b"IDAT")
    (length,) = struct.unpack(">I", data[idat - 4 : idat])
    raw = zlib.decompress(data[idat + 4 : idat + 4 + length])
    rows = np.frombuffer(raw, np.uint8).reshape(4, 1 + 5 * 3)
    assert (rows[:, 0] == 0).all()
    assert np.array_equal(rows[:, 1:].reshape(4, 5, 3), rgb)


def test_heatmap_is_monotone_in_brightness():
    img = png.heatmap(np.linspace(0, 1, 50)[None, :])
    luma = img[0].astype(float) @ [0.299, 0.587, 0.114]
    assert np.all(np.diff(luma) >= -1e-9)
    assert png.heatmap(np.zeros((2, 3)), cell=(4, 2)).shape == (8, 6, 3)
