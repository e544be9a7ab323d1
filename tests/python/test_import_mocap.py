"""training.import_mocap: real CMU/CC_Base files, Blender's own BVH importer as an independent
reading, a unit/axis/rate twin, broken files."""

import json
import pathlib
import shutil
import subprocess
import tarfile

import numpy as np
import pytest

from training import import_mocap
from training.data import mocap_captions as mc
from training.data import skeleton
from training.data.bvh import BvhError, parse_bvh

REPO = pathlib.Path(__file__).resolve().parents[2]
CMU = REPO.parent / "shared" / "data" / "cmu-iclone"


def _write_bvh(path, unit=0.01, z_up=False, fps=60, seconds=3.0, names=None):
    """A small humanoid (3-joint spine, arms, legs with toes) walking in place: the same motion in
    any unit, up axis and frame rate (the pose is a function of time, sampled at fps)."""
    n = names or {}
    joints = [  # name, parent, offset in metres (Y up, facing +Z, left = +X)
        ("Hips", None, (0, 0.95, 0)), ("LeftUpLeg", "Hips", (0.09, -0.05, 0)), ("LeftLeg", "LeftUpLeg", (0, -0.42, 0)),
        ("LeftFoot", "LeftLeg", (0, -0.42, 0)), ("LeftToeBase", "LeftFoot", (0, -0.06, 0.14)),
        ("RightUpLeg", "Hips", (-0.09, -0.05, 0)), ("RightLeg", "RightUpLeg", (0, -0.42, 0)),
        ("RightFoot", "RightLeg", (0, -0.42, 0)), ("RightToeBase", "RightFoot", (0, -0.06, 0.14)),
        ("Spine", "Hips", (0, 0.12, 0)), ("Spine1", "Spine", (0, 0.14, 0)), ("Spine2", "Spine1", (0, 0.14, 0)),
        ("Neck", "Spine2", (0, 0.15, 0)), ("Head", "Neck", (0, 0.1, 0)),
        ("LeftShoulder", "Spine2", (0.05, 0.1, 0)), ("LeftArm", "LeftShoulder", (0.12, 0, 0)),
        ("LeftForeArm", "LeftArm", (0.27, 0, 0)), ("LeftHand", "LeftForeArm", (0.25, 0, 0)),
        ("RightShoulder", "Spine2", (-0.05, 0.1, 0)), ("RightArm", "RightShoulder", (-0.12, 0, 0)),
        ("RightForeArm", "RightArm", (-0.27, 0, 0)), ("RightHand", "RightForeArm", (-0.25, 0, 0)),
    ]  # fmt: skip

    def conv(v):  # metres/Y-up -> file units/axes
        x, y, z = v
        return (x / unit, -z / unit, y / unit) if z_up else (x / unit, y / unit, z / unit)

    lines = ["HIERARCHY"]
    kids = {}
    for name, parent, _ in joints:
        kids.setdefault(parent, []).append(name)
    info = {name: off for name, _, off in joints}

    def emit(name, depth):
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {n.get(name, name)}")
        lines.append(pad + "{")
        lines.append(pad + "  OFFSET " + " ".join(f"{v:.6f}" for v in conv(info[name])))
        ch = "Xposition Yposition Zposition " if depth == 0 else ""
        lines.append(pad + f"  CHANNELS {6 if depth == 0 else 3} {ch}Zrotation Xrotation Yrotation")
        for k in kids.get(name, []):
            emit(k, depth + 1)
        if name not in kids:
            lines.extend([pad + "  End Site", pad + "  {", pad + "    OFFSET 0 0 0", pad + "  }"])
        lines.append(pad + "}")

    emit("Hips", 0)
    frames = int(seconds * fps) + 1
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1.0 / fps:.8f}"]
    emitted = []

    def walk(name):
        emitted.append(name)
        for k in kids.get(name, []):
            walk(k)

    walk("Hips")
    for f in range(frames):
        t = f / fps
        swing = 25 * np.sin(2 * np.pi * 0.8 * t)
        vals = []
        for name in emitted:
            rx = 0.0
            if name == "LeftUpLeg":
                rx = swing
            elif name == "RightUpLeg":
                rx = -swing
            elif name in ("LeftLeg", "RightLeg"):
                rx = 10 + 10 * np.sin(2 * np.pi * 0.8 * t)
            if name == "Hips":
                # only X rotations: the Y-up -> Z-up change of axes is itself a turn about X, so
                # the same angles give the same motion in both files
                vals += list(conv((0.1 * t, 0.95, 0.3 * t))) + [0.0, 0.0, 0.0]
            else:
                vals += [0.0, rx, 0.0]
        lines.append(" ".join(f"{v:.6f}" for v in vals))
    path.write_text("\n".join(lines) + "\n")
    return path


def _captions(folder, names, text="walk"):
    p = folder / "captions.tsv"
    p.write_text("file\ttext\n" + "".join(f"{n}\t{text}\n" for n in names))
    return p


def test_twin_units_axis_rate(tmp_path):
    a = _write_bvh(tmp_path / "cm.bvh", unit=0.01, z_up=False, fps=60)
    b = _write_bvh(tmp_path / "m.bvh", unit=1.0, z_up=True, fps=24)
    ja, ia = import_mocap.load_clip(a, None)
    jb, ib = import_mocap.load_clip(b, None)
    assert (ia["unit"], ia["up"], ib["unit"], ib["up"]) == ("cm", "+Y", "m", "+Z")
    assert ia["skeleton"] == ib["skeleton"] == "mixamo"
    assert len(ja) == len(jb) == 61
    # same joints after the feature pipeline's floor and facing normalisation
    fa = skeleton.features_to_joints(skeleton.joints_to_features(ja))
    fb = skeleton.features_to_joints(skeleton.joints_to_features(jb))
    assert np.abs(fa - fb).max() < 0.01  # 24 fps -> 20 fps is interpolated: within 1 cm


def test_twin_gives_the_same_dataset(tmp_path):
    """The whole import (captions, split, windows, mirrors, features) of the cm/Y-up/60 fps file and
    of its metres/Z-up/24 fps twin: the same motions, the same captions, joints within 1 cm."""
    out = {}
    for tag, unit, z_up, fps in (("cm", 0.01, False, 60), ("m", 1.0, True, 24)):
        src = tmp_path / tag
        src.mkdir()
        _write_bvh(src / "take.bvh", unit=unit, z_up=z_up, fps=fps, seconds=12.0)  # long: two windows
        caps = _captions(src, ["take.bvh"], text="a person walks in place, swinging the left leg.")
        rep = import_mocap.import_library(src, caps, tmp_path / f"ds-{tag}", name="twin", log=lambda *_: None)
        assert not rep["rejected_files"] and not rep["rejected_rows"], rep
        index = json.loads((tmp_path / f"ds-{tag}" / "index.json").read_text())
        out[tag] = (index, np.load(tmp_path / f"ds-{tag}" / "features.npy"), rep["files"]["take.bvh"])
    (ia, fa, info_a), (ib, fb, info_b) = out["cm"], out["m"]
    assert (info_a["unit"], info_a["up"], info_b["unit"], info_b["up"]) == ("cm", "+Y", "m", "+Z")
    keys = ("id", "length", "split", "captions", "mirrored", "content")
    assert [{k: it[k] for k in keys} for it in ia["items"]] == [{k: it[k] for k in keys} for it in ib["items"]]
    assert len(ia["items"]) == 4  # two windows of 196 frames, each mirrored
    assert any("right leg" in c for it in ia["items"] if it["mirrored"] for c in it["captions"])
    worst = 0.0
    for a, b in zip(ia["items"], ib["items"]):
        ja = skeleton.features_to_joints(fa[a["start"] : a["start"] + a["length"]])
        jb = skeleton.features_to_joints(fb[b["start"] : b["start"] + b["length"]])
        worst = max(worst, float(np.abs(ja - jb).max()))
    assert worst < 0.01, worst  # metres: the 24 -> 20 fps resampling interpolates


def test_topology_fallback(tmp_path):
    names = {k: f"bone{i:02d}" for i, k in enumerate(
        ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot",
         "RightToeBase", "Spine", "Spine1", "Spine2", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm",
         "LeftHand", "RightShoulder", "RightArm", "RightForeArm", "RightHand"])}  # fmt: skip
    ref, _ = import_mocap.load_clip(_write_bvh(tmp_path / "named.bvh"), None)
    got, info = import_mocap.load_clip(_write_bvh(tmp_path / "anon.bvh", names=names), None)
    assert info["skeleton"] == "topology"
    assert (
        info["bone_map"]["left_wrist"] == names["LeftHand"] and info["bone_map"]["right_foot"] == names["RightToeBase"]
    )
    assert np.abs(ref - got).max() < 1e-9


def _bad_files(folder):
    good = _write_bvh(folder / "good.bvh").read_text().splitlines()
    motion = good.index("MOTION")
    (folder / "truncated.bvh").write_text("\n".join(good[: motion + 20]) + "\n")
    (folder / "nomotion.bvh").write_text("\n".join(good[:motion]) + "\n")
    bad = list(good)
    bad[motion + 5] = " ".join(bad[motion + 5].split()[:-2])
    (folder / "channels.bvh").write_text("\n".join(bad) + "\n")
    bad = list(good)
    bad[motion + 7] = bad[motion + 7].replace(bad[motion + 7].split()[3], "nan", 1)
    (folder / "nan.bvh").write_text("\n".join(bad) + "\n")
    bad = list(good)
    bad[motion + 1] = "Frames: 1000000"
    (folder / "huge.bvh").write_text("\n".join(bad) + "\n")
    return {"truncated.bvh": "truncated", "nomotion.bvh": "no MOTION", "channels.bvh": "channels",
            "nan.bvh": "non-finite", "huge.bvh": "frame count 1000000"}  # fmt: skip


def test_bad_files_named_with_line_and_rest_imports(tmp_path):
    src = tmp_path / "lib"
    src.mkdir()
    expected = _bad_files(src)
    for name, words in expected.items():
        with pytest.raises(BvhError) as err:
            parse_bvh(src / name)
        assert name in str(err.value) and words in str(err.value)
        assert err.value.line > 0, str(err.value)
    caps = _captions(src, ["good.bvh", *expected, "missing.bvh"])
    rep = import_mocap.import_library(src, caps, tmp_path / "out", log=lambda *_: None)
    assert list(rep["files"]) == ["good.bvh"]
    assert {pathlib.Path(r["file"]).name for r in rep["rejected_files"]} == set(expected)
    assert any("missing.bvh" in r["where"] for r in rep["rejected_rows"])
    index = json.loads((tmp_path / "out" / "index.json").read_text())
    assert index["items"] and (tmp_path / "out" / "mean.npy").exists()


def test_description_sentences():
    assert mc.description_sentences("playground - climb, jump down")[0] == (
        "a person climbs, then jumps down on a playground."
    )
    assert mc.action_phrase("forward jumps") == "jumps forward"
    assert mc.action_phrase("lower self to ground") == "lowers themselves to the ground"
    assert mc.mirror_text("raises the left hand, then the Right") == "raises the right hand, then the Left"


def test_action_key_names_the_first_action():
    """The per-action sampling group of an imported window (training.finetune --new-balance)."""
    assert mc.action_key("a person climbs, then jumps down on a playground.") == "climb"
    assert mc.action_key("someone jumps forward.") == "jump"
    assert mc.action_key("a man punches.") == "punch"
    assert mc.action_key("the person dances, then does a pirouette.") == "dance"
    assert mc.action_key("a person does a crossover dribble, then shoots.") == "dribble"
    assert mc.action_key("a person fights with a sword.") == "fight"
    assert mc.action_key("A person hops forward with both feet for 4 hops.") == "hop"
    assert mc.action_key("a person running in place.") == "run"
    assert mc.action_key("Someone is walking slowly.") == "walk"
    assert mc.action_key("Person taking a hand shower") == "taking"  # not a verb the captions know: as written
    assert mc.action_key("...") == "other"


@pytest.fixture(scope="module")
def cmu_dir(tmp_path_factory):
    if not (CMU / "cmu-iclone-bvh.tar.xz").exists():
        pytest.skip(f"CMU/iClone test data not found at {CMU} (../shared is absent in a fresh clone)")
    out = tmp_path_factory.mktemp("cmu")
    with tarfile.open(CMU / "cmu-iclone-bvh.tar.xz") as tar:
        tar.extractall(out, filter="data")
    return out


def test_every_cmu_file(cmu_dir, tmp_path):
    rep = import_mocap.import_library(cmu_dir, CMU / "captions.tsv", tmp_path / "ds", name="cmu", log=lambda *_: None)
    files = sorted(p.name for p in cmu_dir.rglob("*.bvh"))
    assert len(files) == 61
    # 002_03 (run/jog) lasts 1.45 s: shorter than the 2 s a training motion needs
    assert [pathlib.Path(r["file"]).name for r in rep["rejected_files"]] == ["002_03.bvh"]
    assert "too short" in rep["rejected_files"][0]["reason"]
    for name, info in rep["files"].items():
        assert info["skeleton"] == "cc_base", name
        assert 1.5 <= info["height_m"] <= 1.9, (name, info["height_m"])
        assert (info["unit"], info["up"], round(info["source_fps"])) == ("cm", "+Y", 60)
    index = json.loads((tmp_path / "ds" / "index.json").read_text())
    feats = np.load(tmp_path / "ds" / "features.npy")
    assert index["fps"] == 20
    for it in index["items"][:40]:
        j = skeleton.features_to_joints(feats[it["start"] : it["start"] + it["length"]])
        assert abs(j[..., 1].min()) < 0.02, it["id"]  # feet on the floor
    # each window is grouped by its first action, mirrored twins alike (per-action draws)
    groups = {it["id"]: it["group"] for it in index["items"]}
    assert groups["001_01_0000"] == groups["001_01_0000_M"] == "cmu:jump"
    assert groups["006_02_0000"] == "cmu:dribble" and groups["002_07_0000"] == "cmu:fight"
    assert groups["001_08_0098"] == "cmu:sit"  # "climb, sit, dangle legs, ...": its second share


# Blender's importer on three kinds of motion: jumps, a cartwheel with pirouettes, swordplay.
BLENDER_FILES = ["001_01.bvh", "005_06.bvh", "002_07.bvh"]


@pytest.mark.parametrize("name", BLENDER_FILES)
def test_joints_match_blenders_bvh_importer(cmu_dir, tmp_path, name):
    """The imported clip's 22 joints (metres, Y up, 20 fps) against the bone heads of Blender's
    io_anim_bvh importer (run under blender -b, tests/blender/bvh_joints.py) at the same source
    frames, put through the same skeleton map: within 1 cm."""
    from training.data import mocap_skeleton as ms
    from training.data.bvh import world_positions

    if shutil.which("blender") is None:
        pytest.skip("blender is not installed (Debian: apt-get install blender)")
    path = next(cmu_dir.rglob(name))
    out = tmp_path / "blender.json"
    script = REPO / "tests" / "blender" / "bvh_joints.py"
    cmd = ["blender", "-b", "--factory-startup", "-noaudio", "--python-exit-code", "1", "--python", str(script),
           "--", "--bvh", str(path), "--out", str(out), "--every", "3"]  # fmt: skip
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and out.exists(), run.stdout[-2000:] + run.stderr[-2000:]
    ref = json.loads(out.read_text())
    joints, info = import_mocap.load_clip(path, None)
    assert (info["unit"], info["up"], round(info["source_fps"])) == ("cm", "+Y", 60)
    motion = parse_bvh(path)
    names = list(ref["names"])
    heads = np.asarray(ref["heads"])[:, [names.index(n) for n in motion.names]]
    # Blender's world is Z up (the importer's default axis conversion: forward -Z, up Y): back to
    # the file's Y-up axes, centimetres -> metres
    heads = np.stack([heads[..., 0], heads[..., 2], -heads[..., 1]], -1) * 0.01
    smap = ms.resolve(motion, world_positions(motion)[0], None)
    blender_joints = ms.to_joints(heads, motion.names, smap)
    # source frame 3k is the imported clip's frame k (60 -> 20 fps)
    assert list(ref["frames"][: len(joints)]) == [3 * k for k in range(len(joints))]
    n = min(len(joints), len(blender_joints))
    assert n >= len(joints) - 1
    err = np.linalg.norm(joints[:n] - blender_joints[:n], axis=-1)
    assert err.max() < 0.01, (name, float(err.max()))
