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


def _standing(frames=120):
    joints = np.zeros((frames, 22, 3))
    joints[:, 1] = [0.1, 0, 0]  # left hip
    joints[:, 2] = [-0.1, 0, 0]  # right hip
    joints[:, 20] = [0.2, -0.3, 0]  # left wrist, hanging
    joints[:, 21] = [-0.2, -0.3, 0]
    return joints


def test_posture_marks_the_frames_a_pose_is_held_whatever_the_heading():
    joints = _standing()
    joints[50:90, 21, 1] = 0.6  # the right hand is held up for 40 frames
    yaw = np.linspace(0, 3.0, 120)  # while the body turns on the spot
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    turned = joints.copy()
    turned[..., 0] = c * joints[..., 0] - s * joints[..., 2]
    turned[..., 2] = s * joints[..., 0] + c * joints[..., 2]
    held = edit_effects.active(edit_effects.curve(turned, edit_effects.RIGHT_ARM, "posture"))
    truth = np.zeros(120, bool)
    truth[50:90] = True
    assert edit_effects.iou(held, truth) > 0.9
    # Speed only sees the two moments the hand goes up and down.
    moving = edit_effects.active(edit_effects.curve(turned, edit_effects.RIGHT_ARM, "speed"))
    assert edit_effects.iou(moving, truth) < 0.4


def test_posture_from_a_standing_take_marks_a_pose_held_for_most_of_the_take():
    joints = _standing()
    joints[10:110, 21, 1] = 0.6  # the hand is up for 100 of 120 frames: the median is "up"
    truth = np.zeros(120, bool)
    truth[10:110] = True
    from_median = edit_effects.active(edit_effects.curve(joints, edit_effects.RIGHT_ARM, "posture"))
    assert edit_effects.iou(from_median, truth) < 0.2  # the standing frames read as active
    from_rest = edit_effects.curve(joints, edit_effects.RIGHT_ARM, "posture", neutral=_standing())
    assert edit_effects.iou(edit_effects.active(from_rest), truth) > 0.9


def test_pose_amount_is_zero_for_the_neutral_pose_and_grows_with_the_pose():
    neutral = _standing()
    raised = _standing()
    raised[:, 21, 1] = 0.6
    assert edit_effects.pose_amount(neutral, neutral, edit_effects.RIGHT_ARM) < 1e-9
    assert edit_effects.pose_amount(raised, neutral) > 0


def test_markdown_renders_every_edit_of_a_report():
    r = {
        "emphasis_scale": [{"prompt": "p", "word": "w", "energy": [[1.0, 2.0], [1.0, 3.0]], "monotonic": 1.0}],
        "emphasis_weight": [],
        "erase": [{"prompt": "p", "word": "w", "measure": "posture", "anchored": True, "left_inside": [0.5],
                   "mean_joint_change_outside_m": [0.001]}],
        "replace": [{"reference": "a", "edited": "b", "retrieves_new_words": [True], "distance_margin": [0.3],
                     "active_iou": [0.7]}],
        "shift": [{"prompt": "p", "measure": "speed", "ratio": 0.25, "steps": [0, 10], "lags": [30], "wanted_lag": 30}],
        "variations": [{"prompt": "p", "count": 4, "pairwise_joint_distance_m": [0.05],
                        "share_closer_to_example_than_other_prompts": [1.0]}],
        "ground": [{"prompt": "p", "word": "w", "measure": "posture", "mask": [60, 100], "iou_grounded": [0.9],
                    "iou_baseline": [0.1]}],
    }  # fmt: skip
    table = edit_effects.markdown(r).splitlines()
    assert len(table) == 2 + 6
    assert "2/2 seeds" in table[2] and "2.00, 3.00" in table[2]
    assert "pose (distance from standing) left inside / unedited 0.50" in table[3]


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
