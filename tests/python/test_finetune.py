"""training.finetune: the mixture of sources at stated shares, the licence of a mix, and a smoke
fine-tune of the bundled model on a small Bandai-Namco build plus five imported CMU files
(only the action adapter's weights change, the new takes join its actions, model-card metadata,
draws per source, resuming, the native engine loads it and runs the base bit for bit where the
adapter is off), and a short one of a model without an adapter (all its weights train).

The smoke run reads ../shared (the Bandai-Namco archive, the CMU library) and skips without it.
"""

import json
import pathlib
import random
import tarfile

import numpy as np
import pytest

from training import finetune
from training.config import ConfigError, DataConfig, TrainingConfig
from training.data.datasets import BANDAI_LICENCE, mixture_from_config

REPO = pathlib.Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared" / "data"
ARCHIVE = SHARED / "bandai-namco" / "bandai-namco-train.tar.xz"
CMU = SHARED / "cmu-iclone"
DEFAULT_MODEL = REPO / "models" / "motionclr-default.safetensors"
CMU_LICENCE = (
    "CMU Graphics Lab Motion Capture Database: free for research and commercial use (acknowledge mocap.cs.cmu.edu)"
)
# jumps; climbing and jumping down; punches; dribbling; walking
CMU_FILES = ["001_01.bvh", "001_14.bvh", "002_05.bvh", "006_02.bvh", "002_01.bvh"]


def _dataset(root: pathlib.Path, name: str, groups: dict, licence: str | None = "free") -> pathlib.Path:
    """A built dataset folder: per group, that many 60-frame training motions (and one validation)."""
    root.mkdir(parents=True)
    items, start = [], 0
    for g, n in groups.items():
        for k in range(n + 1):
            items.append({"start": start, "length": 60, "id": f"{g}{k}", "split": "train" if k < n else "val",
                          "content": g, "group": g, "captions": [f"a person does {g} number {k}."]})  # fmt: skip
            start += 60
    rng = np.random.default_rng(len(items))
    np.save(root / "features.npy", rng.normal(size=(start, 263)).astype(np.float32))
    np.save(root / "mean.npy", np.zeros(263, np.float32))
    np.save(root / "std.npy", np.ones(263, np.float32))
    index = {"version": "mocap-v1", "fps": 20, "name": name, "items": items} | ({"licence": licence} if licence else {})
    (root / "index.json").write_text(json.dumps(index))
    return root


def test_shares_from_the_command_line():
    assert finetune.parse_data("a/b") == (pathlib.Path("a/b"), None)
    assert finetune.parse_data("a/b:0.25") == (pathlib.Path("a/b"), 0.25)
    assert finetune.parse_data("C:/x:y") == (pathlib.Path("C:/x:y"), None)  # a colon of the path
    with pytest.raises(SystemExit, match="between 0 and 1"):
        finetune.parse_data("a:1.5")
    # the original's share; unstated new ones split the rest by their training motions
    assert finetune.assign_shares(0.5, [None, None], [100, 300]) == [0.5, 0.125, 0.375]
    assert finetune.assign_shares(0.6, [0.1, None], [5, 7]) == [0.6, 0.1, 0.3]
    assert finetune.assign_shares(0.7, [0.3], [9]) == [0.7, 0.3]
    with pytest.raises(SystemExit, match="sum to 0.9"):
        finetune.assign_shares(0.6, [0.3], [9])
    with pytest.raises(SystemExit, match="leave"):
        finetune.assign_shares(0.6, [0.4, None], [9, 9])
    with pytest.raises(SystemExit, match="original-share"):
        finetune.assign_shares(1.0, [None], [9])


def test_licence_of_a_mix():
    cmu = {"name": "cmu", "licence": CMU_LICENCE, "role": "new"}
    bandai = {"name": "bandai-namco", "licence": BANDAI_LICENCE, "role": "original"}
    mixed = finetune.combined_licence("CC BY-NC 4.0 (weights trained on ...)", [bandai, cmu])
    assert mixed.startswith("CC BY-NC 4.0: non-commercial use only") and CMU_LICENCE in mixed
    # Bandai data in the mix binds it even when the base model's licence were free
    assert finetune.combined_licence("MIT", [bandai, cmu]).startswith("CC BY-NC 4.0")
    free = finetune.combined_licence("MIT", [dict(cmu, role="original")])
    assert "non-commercial" not in free and CMU_LICENCE in free

    # a fine-tune of a fine-tune names the first weights' licence once and each source once
    base = "CC BY-NC 4.0 (weights trained on ...)"
    again = finetune.combined_licence(mixed, [bandai, cmu])
    assert again == mixed and again.count(base) == 1 and again.count(CMU_LICENCE) == 1
    nested = finetune.NC_PREFIX + finetune.NC_PREFIX + base + "; data: x)" + "; data: y)"  # session-19 files
    assert finetune.root_licence(nested) == base
    assert finetune.root_licence(finetune.combined_licence(free, [cmu])) == "MIT"
    meta = {"license": mixed, "attribution": f"Bandai Namco; cmu: {CMU_LICENCE}"}
    _, attribution = finetune.licence_and_attribution(meta, [bandai, cmu])
    assert attribution == f"Bandai Namco; cmu: {CMU_LICENCE}"


def test_mixture_draws_at_the_stated_shares(tmp_path):
    """The trainer's draw (random.choices over the mixture's weights) counted per source over
    20,000 draws: each source's share within 0.01 of the stated one, whatever the sources' sizes;
    a source's own group balance holds within it; every source normalised with the given stats."""
    big = _dataset(tmp_path / "big", "big", {"walk": 300, "kick": 4})
    small = _dataset(tmp_path / "small", "small", {"jump": 5, "climb": 3})
    stats = _dataset(tmp_path / "stats", "stats", {"x": 1})
    np.save(stats / "mean.npy", np.full(263, 0.5, np.float32))
    cfg = TrainingConfig.from_dict({
        "model": {}, "data": {"kind": "mixture", "stats": str(stats), "sources": [
            {"root": str(big), "share": 0.7, "balance": {"power": 0.0}},  # the groups equally often
            {"root": str(small), "share": 0.3}]}})  # fmt: skip
    mix = mixture_from_config(cfg.data, "train", 196)
    assert mix.names == ["big", "small"] and len(mix) == 304 + 8
    weights = mix.sampling_weights(None)
    assert abs(sum(weights) - 1) < 1e-9
    rng = random.Random(0)
    draws = rng.choices(range(len(mix)), weights=weights, k=20000)
    by_source = {n: 0 for n in mix.names}
    by_group = {}
    for i in draws:
        by_source[mix.source_of(i)] += 1
        k, j = mix.locate(i)
        g = mix.datasets[k].groups[j]
        by_group[g] = by_group.get(g, 0) + 1
    assert abs(by_source["big"] / 20000 - 0.7) < 0.01 and abs(by_source["small"] / 20000 - 0.3) < 0.01
    assert abs(by_group["kick"] / by_source["big"] - 0.5) < 0.02  # 4 kicks beside 300 walks: balanced
    assert abs(by_group["jump"] / by_source["small"] - 5 / 8) < 0.02  # uniform over motions
    _, x, _ = mix.sample(len(mix) - 1, random.Random(0))
    last = mix.datasets[1].items[-1]  # the mixture's last motion: the small source's last training one
    raw = np.load(small / "features.npy")[last["start"] + 1 : last["start"] + last["length"]]  # crops skip frame 0
    assert np.allclose(x, raw - 0.5, atol=1e-6)  # the stats' mean, not the source's own
    assert mix.captions() == sorted(set(mix.datasets[0].captions()) | set(mix.datasets[1].captions()))


def test_mixture_config_is_checked():
    with pytest.raises(ConfigError, match="sum to 1"):
        DataConfig(kind="mixture", sources=TrainingConfig.from_dict(
            {"model": {}, "data": {"kind": "mixture", "sources": [{"root": "a", "share": 0.5}]}}).data.sources)  # fmt: skip
    with pytest.raises(ConfigError, match="data.sources\\[1\\].shar"):
        TrainingConfig.from_dict({"model": {}, "data": {"kind": "mixture", "sources": [
            {"root": "a", "share": 0.5}, {"root": "b", "shar": 0.5}]}})  # fmt: skip
    with pytest.raises(ConfigError, match="needs data.kind 'mixture'"):
        TrainingConfig.from_dict({"model": {}, "data": {"sources": [{"root": "a", "share": 1.0}]}})
    cfg = TrainingConfig.from_dict({"model": {}, "data": {"kind": "mixture", "sources": [
        {"root": "a", "share": 0.25, "balance": {"power": 0.5}}, {"root": "b", "share": 0.75}]}})  # fmt: skip
    assert TrainingConfig.from_dict(cfg.to_dict()) == cfg


def test_sources_are_refused_with_reasons(tmp_path):
    orig = _dataset(tmp_path / "orig", "orig", {"walk": 3})
    nolic = _dataset(tmp_path / "nolic", "nolic", {"jump": 3}, licence=None)
    parser = finetune.make_parser()

    def plan(*extra):
        return finetune.plan_sources(parser.parse_args(["--out", "x.safetensors", "--original", str(orig), *extra]))

    with pytest.raises(SystemExit, match="states no licence; give it with --licence nolic="):
        plan("--data", str(nolic))
    with pytest.raises(SystemExit, match="not a dataset folder"):
        plan("--data", str(tmp_path / "missing"))
    with pytest.raises(SystemExit, match="share a name"):
        plan("--data", str(orig))
    got = plan("--data", f"{nolic}:0.4", "--original-share", "0.6", "--licence", "nolic=CC0")
    assert [(s["name"], s["role"], s["share"], s["licence"]) for s in got] == [
        ("orig", "original", 0.6, "free"), ("nolic", "new", 0.4, "CC0")]  # fmt: skip
    # a new source is balanced over its actions (--new-balance, default 0.25); 1 is uniform
    assert got[1]["balance"] == {"power": 0.25, "fixed": {}}
    assert plan("--data", str(nolic), "--licence", "nolic=CC0", "--new-balance", "1")[1]["balance"]["power"] == 1
    with pytest.raises(SystemExit, match="--new-balance must be between 0 and 1"):
        plan("--data", str(nolic), "--licence", "nolic=CC0", "--new-balance", "2")


# --- the smoke fine-tune -----------------------------------------------------------------------


def _need_shared():
    for path in (ARCHIVE, CMU / "cmu-iclone-bvh.tar.xz", CMU / "captions.tsv"):
        if not path.exists():
            pytest.skip(f"{path} is absent: the smoke fine-tune needs ../shared next to the repository")


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """A Bandai-Namco build of 32 clips and five CMU files imported with training.import_mocap."""
    _need_shared()
    from training import import_mocap
    from training.data.build_dataset import build
    from training.eval.clips import extract_sample

    tmp = tmp_path_factory.mktemp("finetune-data")
    subset = extract_sample(ARCHIVE, tmp / "bn-subset", 32)
    bandai = build(subset, tmp / "bn", n_compositions=24, n_stops=24, seed=3)
    bvh = tmp / "cmu-bvh"
    with tarfile.open(CMU / "cmu-iclone-bvh.tar.xz") as tar:
        members = [m for m in tar.getmembers() if pathlib.Path(m.name).name in CMU_FILES]
        tar.extractall(bvh, members=members, filter="data")
    rep = import_mocap.import_library(bvh, CMU / "captions.tsv", tmp / "cmu", name="cmu-test", licence=CMU_LICENCE,
                                      log=lambda *_: None)  # fmt: skip
    assert sorted(rep["files"]) == sorted(CMU_FILES)
    return bandai, tmp / "cmu"


STEPS, BATCH = 12, 8


@pytest.fixture(scope="module")
def finetuned(sources, tmp_path_factory):
    """Two sittings: the first stops on a CPU budget after its first step, the second resumes."""
    bandai, cmu = sources
    tmp = tmp_path_factory.mktemp("finetune-run")
    out = tmp / "ft.safetensors"
    argv = ["--from", str(DEFAULT_MODEL), "--original", str(bandai), "--original-share", "0.7",
            "--data", f"{cmu}:0.3", "--out", str(out), "--run-dir", str(tmp / "run"), "--steps", str(STEPS),
            "--batch-size", str(BATCH), "--warmup", "2", "--lr", "1e-3", "--ema-decay", "0.5", "--config",
            str(REPO / "training" / "configs" / "tiny.json"), "--threads", "1", "--no-eval"]  # fmt: skip
    assert finetune.main([*argv, "--cpu-minutes", "0.0001"]) == 0
    first = json.loads(finetune._read_meta(out)["finetune"])
    assert finetune.main(argv) == 0
    return out, tmp / "run", first


def _adapter_masks(path: pathlib.Path) -> dict:
    from training.grow import adapter_masks
    from training.model.io import load_exported

    model, _, _, _ = load_exported(path)
    return {k: v.numpy() for k, v in adapter_masks(model).items()}


def test_smoke_finetune_changes_only_the_adapter(finetuned):
    from safetensors.numpy import load_file

    out, _, first = finetuned
    assert first["steps"] == 1  # the first sitting stopped on its budget after one step
    base, new = load_file(str(DEFAULT_MODEL)), load_file(str(out))
    weights = [k for k in base if not k.startswith(("meta.", "known_actions."))]
    assert set(weights) <= set(new)
    masks = _adapter_masks(DEFAULT_MODEL)
    assert masks, "the bundled model has an action adapter"
    changed = [k for k in weights if not np.array_equal(base[k], new[k])]
    delta = max(float(np.abs(base[k].astype(np.float32) - new[k].astype(np.float32)).max()) for k in weights)
    print(f"{len(changed)} of {len(weights)} tensors changed ({len(masks)} hold adapter entries), by up to {delta:.3g}")
    for k in weights:  # every entry outside the adapter is the bundled model's, bit for bit
        keep = ~masks[k] if k in masks else np.ones(base[k].shape, bool)
        assert np.array_equal(base[k][keep], new[k][keep]), k
    assert len(changed) > 0.5 * len(masks), f"only {len(changed)} of {len(masks)} adapter tensors changed"
    assert 1e-4 < delta < 0.5, delta  # moved, and not blown up
    assert np.array_equal(base["meta.mean"], new["meta.mean"]) and np.array_equal(base["meta.std"], new["meta.std"])


def test_a_model_without_an_adapter_trains_all_its_weights(sources, tmp_path):
    from safetensors.numpy import load_file

    plain = REPO / "models" / "candidates" / "motionclr-lang-bn5-step1200.safetensors"
    assert not _adapter_masks(plain)
    bandai, cmu = sources
    out = tmp_path / "plain.safetensors"
    assert finetune.main(["--from", str(plain), "--original", str(bandai), "--data", f"{cmu}:0.3",
                          "--original-share", "0.7", "--out", str(out), "--run-dir", str(tmp_path / "run"),
                          "--steps", "4", "--batch-size", "4", "--warmup", "1", "--lr", "2e-4", "--ema-decay", "0.5",
                          "--config", str(REPO / "training" / "configs" / "tiny.json"), "--threads", "1",
                          "--no-eval"]) == 0  # fmt: skip
    base, new = load_file(str(plain)), load_file(str(out))
    weights = [k for k in base if not k.startswith(("meta.", "known_actions."))]
    changed = [k for k in weights if not np.array_equal(base[k], new[k])]
    print(f"{len(changed)} of {len(weights)} tensors changed")
    assert len(changed) > 0.9 * len(weights), f"only {len(changed)} of {len(weights)} tensors changed"
    assert finetune._read_meta(out)["config"] == finetune._read_meta(plain)["config"]


def test_smoke_finetune_metadata(finetuned, sources):
    out, run, _ = finetuned
    meta = finetune._read_meta(out)
    base = finetune._read_meta(DEFAULT_MODEL)
    assert meta["license"].startswith("CC BY-NC 4.0: non-commercial use only")
    assert BANDAI_LICENCE in meta["license"] and CMU_LICENCE in meta["license"]
    assert "Bandai Namco Research" in meta["attribution"] and f"cmu-test: {CMU_LICENCE}" in meta["attribution"]
    assert meta["model_name"] == "ft" and meta["default_guidance"] == base["default_guidance"]
    # The network is the base's; the CMU takes the base's own actions do not cover join the
    # adapter's actions (the walk stays the base's walk)
    config, base_config = json.loads(meta["config"]), json.loads(base["config"])
    added = config["adapter_actions"][len(base_config["adapter_actions"]) :]
    assert config | {"adapter_actions": base_config["adapter_actions"]} == base_config
    assert config["adapter_actions"][: len(base_config["adapter_actions"])] == base_config["adapter_actions"]
    assert "cmu-test:001_01" in added and "cmu-test:006_02" in added and "cmu-test:002_01" not in added, added
    # the added takes run at the new data's guidance (--new-guidance 2.5), the walk and the base's
    # own actions at the default
    assert json.loads(meta["action_guidance"]) == {a: 2.5 for a in added}
    ft = json.loads(meta["finetune"])
    assert ft["steps"] == ft["steps_total"] == STEPS and ft["batch_size"] == BATCH
    assert int(meta["train_steps"]) == STEPS and ft["base"]["train_steps"] is None  # the bundled file records none
    assert ft["base"]["file"] == DEFAULT_MODEL.name and len(ft["base"]["sha256"]) == 64
    # the original data kept the bundled model's answers: the teacher of the lineage, recorded
    assert ft["teacher"] == {"file": DEFAULT_MODEL.name, "sha256": ft["base"]["sha256"]}
    srcs = {s["name"]: s for s in ft["sources"]}
    assert list(srcs) == ["bandai-namco", "cmu-test"]
    assert (srcs["bandai-namco"]["role"], srcs["bandai-namco"]["share"]) == ("original", 0.7)
    assert (srcs["cmu-test"]["role"], srcs["cmu-test"]["share"]) == ("new", 0.3)
    assert srcs["bandai-namco"]["licence"] == BANDAI_LICENCE and srcs["cmu-test"]["licence"] == CMU_LICENCE
    # The draws per source, counted by the trainer across both sittings: the stated ratio within
    # four binomial standard deviations of STEPS x BATCH draws
    n = srcs["bandai-namco"]["sampled"] + srcs["cmu-test"]["sampled"]
    assert n == STEPS * BATCH
    sd = (0.3 * 0.7 / n) ** 0.5
    assert abs(srcs["cmu-test"]["sampled"] / n - 0.3) < 4 * sd, srcs
    # The vocabulary: the base model's, with the CMU takes added as actions
    vocab = json.loads(meta["known_actions"])
    base_vocab = json.loads(base["known_actions"])
    assert vocab["threshold"] == base_vocab["threshold"]
    assert vocab["actions"][: len(base_vocab["actions"])] == base_vocab["actions"]
    added = [a for a in vocab["actions"] if a["content"].startswith("cmu-test:")]
    items = json.loads((sources[1] / "index.json").read_text())["items"]
    assert {a["content"] for a in added} == {"cmu-test:" + it["take"] for it in items if it["split"] == "train"}
    assert vocab["dataset"].endswith("cmu-test (mocap-v1, train split)")
    card = out.with_suffix(".md").read_text()
    assert "| cmu-test | new |" in card and CMU_LICENCE in card and "CC BY-NC 4.0" in card
    assert f"kept the answers of `{DEFAULT_MODEL.name}`" in card
    assert (run / "ckpt.pt").exists() and (run / "finetune.json").exists()


def test_smoke_finetune_refuses_another_run_in_its_folder(finetuned, sources):
    out, run, _ = finetuned
    bandai, cmu = sources
    with pytest.raises(SystemExit, match="holds another fine-tune"):
        finetune.main(["--from", str(DEFAULT_MODEL), "--original", str(bandai), "--original-share", "0.5",
                       "--data", str(cmu), "--out", str(out), "--run-dir", str(run), "--steps", str(STEPS),
                       "--no-eval"])  # fmt: skip


def bundled_guidance(motionclr_module) -> float:
    return motionclr_module.Engine(str(DEFAULT_MODEL)).default_guidance


def test_smoke_finetune_loads_in_the_engine(finetuned, sources, motionclr_module, minilm_path, monkeypatch):
    out, _, _ = finetuned
    monkeypatch.setenv("MOTIONCLR_TEXT_ENCODER", str(minilm_path))
    engine = motionclr_module.Engine(str(out))
    info = engine.info
    assert info["has_vocabulary"] and info["metadata"]["license"].startswith("CC BY-NC 4.0")
    contents = {a["content"] for a in engine.known_actions}
    assert "walk" in contents and any(c.startswith("cmu-test:") for c in contents)
    prompt = ["a person jumps forward with both feet.", "a person waves with the right hand."]
    out = engine.generate(prompt, frames=40, seed=0, threads=1, steps=2)
    feats = np.asarray(out["features"])
    assert feats.shape == (2, 40, 263) and np.isfinite(feats).all()
    assert list(out["adapter"]) == [True, False]  # the jump's nearest action is a CMU take; the wave the base's
    assert out["guidance"] == [2.5, bundled_guidance(motionclr_module)]  # the jump at the new data's guidance
    bundled = motionclr_module.Engine(str(DEFAULT_MODEL))
    before = np.asarray(bundled.generate(prompt, frames=40, seed=0, threads=1, steps=2)["features"])
    # the same prompt, seed and sampler give another jump: the fine-tune changed the model; the
    # wave runs the base, which it did not touch
    moved = float(np.abs(feats[0] - before[0]).mean() / np.abs(before[0]).mean())
    print(f"generated jump moved by {moved:.3f} of its mean size; outside/still:", end=" ")
    assert moved > 0.02, moved
    assert np.array_equal(feats[1], before[1])
    # The CMU training captions the bundled model warns about are inside the fine-tuned model's
    # vocabulary
    items = json.loads((sources[1] / "index.json").read_text())["items"]
    captions = sorted({c for it in items if it["split"] == "train" and not it["mirrored"] for c in it["captions"]})
    outside = [c for c in captions if bundled.coverage(c)["warning"]]
    assert len(outside) >= 5, outside
    still = [c for c in outside if engine.coverage(c)["warning"]]
    print(f"{len(outside)} of {len(captions)} CMU training captions outside the bundled model, {len(still)} after")
    assert not still, still


def test_a_second_fine_tune_on_the_same_library_adds_no_take_twice(finetuned, sources):
    """--from a fine-tuned file with the same library again: its takes are rebuilt from the data,
    not added twice, and the teacher is still the bundled model (the lineage's first weights)."""
    from training.data.datasets import dataset_info

    out, _, _ = finetuned
    infos = [dataset_info(root) for root in sources]
    _, vocab_json, report = finetune.vocabulary(out, infos)
    actions = json.loads(vocab_json)["actions"]
    first = json.loads(finetune._read_meta(out)["known_actions"])
    contents = [a["content"] for a in actions]
    assert len(contents) == len(set(contents)) and sorted(contents) == sorted(a["content"] for a in first["actions"])
    assert sorted(report["refreshed"]) == sorted(c for c in contents if c.startswith("cmu-test:"))
    assert json.loads(vocab_json)["dataset"] == first["dataset"]  # the library is named once
    # the same takes switch the adapter on as after the first fine-tune, each once
    routed = json.loads(finetune._read_meta(out)["config"])["adapter_actions"]
    assert finetune.routed_actions(routed, vocab_json, report["adapter_new"]) == tuple(routed)
    assert finetune.first_weights(out) == DEFAULT_MODEL.resolve()
    # the guidance of the new takes is written again for the rebuilt vocabulary: an entry of the
    # base's for a take no longer in it (left to the base) goes, or the engine would refuse the file
    from training.model.motionclr import MotionCLRConfig

    meta = finetune._read_meta(out)
    stale = dict(meta, action_guidance=json.dumps(json.loads(meta["action_guidance"]) | {"cmu-test:gone": 2.5}))
    config = MotionCLRConfig.from_dict(json.loads(meta["config"]))
    guided = finetune.action_guidance(stale, config, vocab_json, {"cmu-test"}, 2.5)
    assert guided == json.loads(meta["action_guidance"]), guided


def test_new_captions_that_restate_a_base_action_are_left_to_it():
    """A new take's clause in other words for a base action ("a man dances": the bundled "dance")
    is not added, so such prompts keep the base's action and guidance; the new actions' are."""
    from training import coverage as cov
    from training.model.text_encoders import MiniLMEncoder

    tensors, meta = cov.read_model(DEFAULT_MODEL)
    base = json.loads(meta[cov.METADATA])["actions"]
    clauses = {"lib:ballet": {"a man dances", "does a pirouette"}, "lib:box": {"someone punches"},
               "lib:hop": {"the person jumps forward", "a person sits on a bench"}}  # fmt: skip
    kept, dropped = finetune.drop_paraphrases(clauses, MiniLMEncoder(), tensors[cov.TENSOR].float().numpy(), base)
    assert dropped == {"a man dances": "dance-short", "someone punches": "punch"}, dropped
    assert kept == {
        "lib:ballet": {"does a pirouette"},
        "lib:hop": {"the person jumps forward", "a person sits on a bench"},
    }
