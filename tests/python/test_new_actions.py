"""training.eval.new_actions: the kinematic checks of the CMU set's actions hold on real takes of
those actions and not on real walks (CMU files imported with training.import_mocap), and every
check sentence is new. Skips without ../shared."""

import json
import pathlib
import tarfile

import numpy as np
import pytest

from training import import_mocap
from training.data import skeleton
from training.eval import new_actions as na

REPO = pathlib.Path(__file__).resolve().parents[2]
CMU = REPO.parent / "shared" / "data" / "cmu-iclone"
FILES = {"001_01.bvh": "jump", "001_14.bvh": "climb", "006_02.bvh": "dribble", "006_03.bvh": "dribble",
         "007_01.bvh": "walk", "007_03.bvh": "walk", "002_01.bvh": "walk"}  # fmt: skip


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    """take -> joints of its first window's first 6 s, for the takes above."""
    if not (CMU / "cmu-iclone-bvh.tar.xz").exists():
        pytest.skip(f"{CMU} is absent: these checks read the CMU library in ../shared")
    tmp = tmp_path_factory.mktemp("new-actions")
    with tarfile.open(CMU / "cmu-iclone-bvh.tar.xz") as tar:
        tar.extractall(tmp / "bvh", members=[m for m in tar.getmembers() if pathlib.Path(m.name).name in FILES],
                       filter="data")  # fmt: skip
    import_mocap.import_library(tmp / "bvh", CMU / "captions.tsv", tmp / "ds", name="cmu", licence="test",
                                log=lambda *_: None)  # fmt: skip
    index = json.loads((tmp / "ds" / "index.json").read_text())
    features = np.load(tmp / "ds" / "features.npy")
    out = {}
    for it in index["items"]:
        if not it["mirrored"] and it["take"] not in out:
            x = features[it["start"] : it["start"] + it["length"]]
            out[it["take"]] = skeleton.features_to_joints(x)[: na.FRAMES]
    assert sorted(out) == sorted(f[:-4] for f in FILES)
    return out


@pytest.mark.parametrize("action", ["jump", "climb", "dribble"])
def test_a_check_passes_on_real_takes_of_its_action_and_not_on_walks(clips, action):
    for take, joints in clips.items():
        kind = FILES[take + ".bvh"]
        m = na.measures(joints)
        passed = na.PREDICATES[action](m)
        print(take, kind, action, passed, m)
        if kind == action:
            assert passed, (take, m)
        if kind == "walk":
            assert not passed, (take, m)


def test_the_check_sentences_are_not_captions_of_the_library():
    from training.data import mocap_captions as mc

    if not (CMU / "captions.tsv").exists():
        pytest.skip(f"{CMU} is absent")
    captions, _ = mc.read_captions(CMU / "captions.tsv")
    texts = {na._normal(row["text"]) for rows in captions.values() for row in rows}
    assert texts and not texts & {na._normal(s) for _, s in na.SENTENCES}
    assert {a for a, _ in na.SENTENCES} == set(na.PREDICATES)
