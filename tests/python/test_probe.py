"""The language probe (training/eval/probe.py): its predicates pass on real motion of their content,
its sentences are not training captions, and it covers every content of the data.

The real clips come from a build of dataset 1 of the shared archive (every content but the raised
and waved hands, which are in dataset 2 and calibrated by `python -m training.eval.probe
--calibrate` on the full build; docs/probe.md). Skips when ../shared is absent.
"""

import json
import pathlib

import numpy as np
import pytest

from training.data import skeleton
from training.eval import probe

REPO = pathlib.Path(__file__).resolve().parents[2]
ARCHIVE = REPO.parent / "shared" / "data" / "bandai-namco" / "bandai-namco-train.tar.xz"
DATASET1_CLIPS = 160  # the archive lists dataset 1 (15 takes of most contents, one of the rare ones) first


@pytest.fixture(scope="module")
def dataset1(tmp_path_factory) -> pathlib.Path:
    if not ARCHIVE.exists():
        pytest.skip(f"{ARCHIVE} is absent: this test needs ../shared next to the repository")
    from training.data.build_dataset import build
    from training.eval.clips import extract_sample

    source = extract_sample(ARCHIVE, tmp_path_factory.mktemp("bn-d1"), DATASET1_CLIPS)
    return build(source, tmp_path_factory.mktemp("built-d1"), n_compositions=0, seed=0, n_stops=40)


def test_predicates_pass_on_real_clips_of_their_content(dataset1):
    report = probe.calibrate(dataset1)
    checked = {key.split(":")[0] for key, r in report.items() if r["clips"]}
    # Dataset 1 holds every content except the raised and waved hands.
    for content in ("walk", "run", "walk-back", "walk-left", "walk-right", "bow", "kick", "punch", "slash",
                    "dance-short", "stop", "stand", "bye", "guide", "call", "respond"):  # fmt: skip
        assert content in checked, f"no real {content} clips in the dataset-1 build"
    for key, r in report.items():
        if r["clips"]:
            assert r["pass"] == 1.0, f"{key}: {r}"


def test_sentences_cover_every_content_and_are_not_training_captions(dataset1):
    items = json.loads((dataset1 / "index.json").read_text())["items"]
    probe.check_not_training_captions(dataset1)  # raises SystemExit naming the clashes
    contents = {c for c, _, _, _ in probe.SENTENCES}
    assert contents >= {it["content"] for it in items if it["group"] not in ("composition", "stop")} - {"dance-long"}
    assert len(probe.SENTENCES) >= 60
    assert set(probe.CALIBRATION) == contents
    for _content, name, side, _ in probe.SENTENCES:
        assert name in probe.PREDICATES and side in (None, "left", "right", "both")


def test_every_dance_window_dances(dataset1):
    # The dance take opens with about 9 s of the performer waiting: windows of that stretch,
    # captioned as dancing, taught the model to stand still for "dances" on some seeds. The build
    # leaves out rare-take windows that are mostly quiet; every dance window left must dance, in
    # both splits, and the take's other windows must still be there.
    items = json.loads((dataset1 / "index.json").read_text())["items"]
    features = np.load(dataset1 / "features.npy", mmap_mode="r")
    dances = [it for it in items if it["group"] == "dance-short"]
    assert {it["split"] for it in dances} == {"train", "val"}
    assert len(dances) >= 40
    for it in dances:
        j = skeleton.features_to_joints(np.asarray(features[it["start"] + 1 : it["start"] + it["length"]]))
        m = probe.measures(j)
        assert probe.dance(m), f"{it['id']}: limb speed {m['limb_speed']:.2f} m/s, forward {m['forward_speed']:.2f}"
