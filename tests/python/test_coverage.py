"""The coverage check (docs/coverage.md): the engine against its Python reference
(training/coverage_score.py), the vocabulary tool (training/coverage.py), the committed model's
calibration, the warnings of generate / the CLI, and the clear errors of bad prompts."""

import json
import pathlib
import subprocess

import numpy as np
import pytest
import torch

from training import coverage as tool
from training import coverage_score as ref
from training.coverage_sentences import IN_DATA, OUT_OF_DATA

REPO = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_MODEL = REPO / "models" / "motionclr-default.safetensors"
CLI = REPO / "build" / "bin" / "motionclr"

# Prompts whose clause split or language verdict is easy to get subtly different.
TRICKY = [
    "A person walks forward, then waves the right hand.",
    "He bows. After that, he waves; and then he kicks!",
    "walks THEN runs, and after that stands",
    "strengthens his arms, 1.5 times. Then, stops",
    "then.",
    "and",
    "  , and then ,  ",
    "someone's dance... then?",
    "人が歩く。then 座る",
    "Der Mann läuft und springt",
    "Une personne saute en l'air.",
    "a man dances the tango con amor",
    "A person dances in a café",
    "Человек идёт вперёд",
    "a person waves 👋👋👋👋 → ★",
    "Uma pessoa dança samba com alegria.",
    "×÷ a walk ÷×",
]


@pytest.fixture(scope="module")
def encoder():
    from training.model.text_encoders import MiniLMEncoder

    torch.set_num_threads(2)
    return MiniLMEncoder()


def nmse(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(((a - b) ** 2).sum() / (b**2).sum())


def test_clauses_and_language_match_the_reference(motionclr_testing):
    native = motionclr_testing
    for prompt in TRICKY + [s for s, _ in IN_DATA + OUT_OF_DATA]:
        assert native._split_clauses(prompt) == ref.split_clauses(prompt), prompt
        assert tuple(native._detect_language(prompt)) == ref.detect_language(prompt), prompt


SIDES = ["waves the Left hand", "steps LEFTWARDS", "walk-turn-right walk and turn right", "looks left and right",
         "eats the leftovers, brightly", "turns right then left", "droite", "a left-handed throw", "gauche à left", ""]  # fmt: skip


def test_sides_match_the_reference(motionclr_testing):
    for text in SIDES + TRICKY:
        assert motionclr_testing._side_of(text) == ref.side_of(text), text
    assert [ref.side_of(t) for t in SIDES[:5]] == ["left", "left", "right", None, None]


def test_sentence_embeddings_match_the_reference(motionclr_testing, minilm_path, encoder):
    texts = [s for s, _ in IN_DATA[:12] + OUT_OF_DATA[:12]] + ["kicks", "a", "waves the right hand"]
    native = motionclr_testing._sentence_embeddings(str(minilm_path), texts)
    python = ref.sentence_embeddings(encoder, texts)
    err = nmse(native, python)
    print(f"sentence embeddings: normalised error {err:.3e}")
    assert native.shape == (len(texts), 384)
    assert err <= 1e-6
    np.testing.assert_allclose(np.linalg.norm(native, axis=1), 1.0, atol=1e-5)


# --- a small model with a small vocabulary (no dataset needed) -----------------------------------

TINY_INDEX = {
    "version": "bn-v2",
    "fps": 20,
    "items": [
        {"split": "train", "group": "walk", "content": "walk",
         "captions": ["A person walks forward.", "someone strolling ahead", "The man walks straight ahead slowly."]},
        {"split": "train", "group": "kick", "content": "kick",
         "captions": ["A person kicks with the right foot.", "kicking the air", "Somebody delivers a kick."]},
        {"split": "train", "group": "wave-right-hand", "content": "wave-right-hand",
         "captions": ["A person waves the right hand.", "waving the right arm"]},
        {"split": "train", "group": "stop", "content": "run+stand",
         "captions": ["A man runs and then stops.", "Someone jogs forward before stopping."]},
        {"split": "train", "group": "composition", "content": "walk+kick",
         "captions": ["A person walks forward, then kicks.", "A person walks and kicks."]},
        {"split": "train", "group": "stand", "content": "stand",
         "captions": ["A person stands still.", "A person.", "someone"]},
        {"split": "val", "group": "bow", "content": "bow", "captions": ["A person bows."]},
    ],
}  # fmt: skip


def test_training_clauses_follow_the_segments():
    clauses = tool.training_clauses(TINY_INDEX)
    assert "bow" not in clauses  # validation items never enter the vocabulary
    assert "kicks" in clauses["kick"]  # a composition's second clause, labelled by its segment
    assert "A person walks forward" in clauses["walk"]
    assert clauses["run"] == {"A man runs"} and "stops" in clauses["stand"]
    assert clauses["run+stand"] == {"Someone jogs forward before stopping"}  # one clause: a sequence
    assert "A person walks and kicks" not in set().union(*clauses.values())  # cannot be cut: skipped
    # A bare subject ("A person.", a standing clip's caption since bn-v5) names no action.
    assert "A person stands still" in clauses["stand"] and not {"A person", "someone"} & clauses["stand"]


def test_farthest_points_and_threshold():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((50, 8))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    a, b = tool.farthest_points(x, 10), tool.farthest_points(x, 10)
    assert a == b and len(set(a)) == 10
    assert tool.farthest_points(x[:4], 10) == [0, 1, 2, 3]
    t = tool.choose_threshold([0.8, 0.85, 0.9], [0.3, 0.4, 0.5])
    assert 0.6 < t < 0.7  # in the middle of the gap, not against either side
    assert tool.auroc([0.8, 0.9], [0.1, 0.2]) == 1.0 and tool.auroc([0.1], [0.9]) == 0.0


@pytest.fixture(scope="module")
def vocab_model(tmp_path_factory, small_model_file, encoder):
    """The small random model with the tiny index's vocabulary, written by the tool's own parts."""
    path = small_model_file[0]
    out = path.parent / "small-vocab.safetensors"
    embeddings, actions = tool.build_vocabulary(TINY_INDEX, encoder, per_action=2, log=lambda *_: None)
    meta_json = tool.vocabulary_metadata(actions, 0.6, "tiny", 2)
    tensors, meta = tool.read_model(path)
    tool.write_model(out, *tool.with_vocabulary(tensors, meta, embeddings, meta_json))
    return out, tool.read_vocabulary(out)


def test_rewriting_keeps_every_tensor_and_replaces_the_vocabulary(small_model_file, vocab_model, encoder):
    out, vocab = vocab_model
    before, meta_before = tool.read_model(small_model_file[0])
    after, meta_after = tool.read_model(out)
    assert set(after) == set(before) | {tool.TENSOR}
    for k, v in before.items():
        assert after[k].dtype == v.dtype and torch.equal(after[k], v), k
    assert {k: v for k, v in meta_after.items() if k != tool.METADATA} == meta_before
    assert after[tool.TENSOR].dtype == torch.float16
    # Single actions first, in the order of ACTION_PHRASES (locomotion, standing, gestures, hands).
    assert [a["content"] for a in vocab.actions] == ["walk", "run", "stand", "kick", "wave-right-hand", "run+stand"]
    # Written again (a new threshold): one vocabulary, no leftover temporary file.
    again = tool.with_vocabulary(after, meta_after, after[tool.TENSOR].numpy(), tool.vocabulary_metadata(vocab.actions, 0.7, "t", 2))  # fmt: skip
    tool.write_model(out, *again)
    assert tool.read_vocabulary(out).threshold == 0.7
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
    out.chmod(0o640)  # a rewrite keeps the file's mode (the temporary file is created private)
    tool.write_model(out, *again)
    assert out.stat().st_mode & 0o777 == 0o640
    tool.write_model(out, *tool.with_vocabulary(after, meta_after, after[tool.TENSOR].numpy(), tool.vocabulary_metadata(vocab.actions, 0.6, "t", 2)))  # fmt: skip


def test_engine_scores_as_the_reference(motionclr_module, vocab_model, encoder):
    out, vocab = vocab_model
    engine = motionclr_module.Engine(str(out))

    def embed(texts):
        return ref.sentence_embeddings(encoder, texts)

    sided = [s for s, _ in IN_DATA + OUT_OF_DATA if ref.side_of(s)][:8]
    assert sided, "the coverage sentences name a side somewhere"
    for prompt in [s for s, _ in IN_DATA[:20] + OUT_OF_DATA[:20]] + TRICKY[:4] + sided:
        got, want = engine.coverage(prompt), vocab.score(prompt, embed)
        assert got["clause_actions"] == want["clause_actions"], prompt
        assert got["checked"]
        assert got["score"] == pytest.approx(want["score"], abs=2e-5), prompt
        assert got["clause"] == want["clause"], prompt
        assert got["flagged"] == want["flagged"] or abs(want["score"] - vocab.threshold) < 2e-5, prompt
        assert [n["content"] for n in got["nearest"]] == [c for c, _, _ in want["nearest"]], prompt
        assert got["non_english"] == want["non_english"], prompt
        assert got["warning"] == (got["flagged"] or got["non_english"])


def test_info_and_known_actions(motionclr_module, vocab_model, small_model_file):
    engine = motionclr_module.Engine(str(vocab_model[0]))
    info = engine.info
    assert info["has_vocabulary"] and info["coverage_threshold"] == pytest.approx(0.6)
    assert {a["phrase"] for a in engine.known_actions} >= {"kick", "walk forward", "run, then stand still"}
    assert [a["sequence"] for a in engine.known_actions if a["content"] == "run+stand"] == [True]
    assert info["parameters"] == motionclr_module.Engine(str(small_model_file[0])).info["parameters"]


def test_generate_flags_but_still_generates(motionclr_module, vocab_model):
    engine = motionclr_module.Engine(str(vocab_model[0]))
    prompts = ["A person walks forward.", "A person swims breaststroke.", "Una persona salta y luego se sienta."]
    out = engine.generate(prompts, frames=20, steps=1, threads=1)
    assert out["joints"].shape[0] == 3  # every prompt generated
    cov = out["coverage"]
    assert [c["warning"] for c in cov] == [False, True, True]
    assert cov[0]["score"] > 0.6 and cov[0]["message"] == ""
    assert cov[1]["flagged"] and not cov[1]["non_english"]
    assert cov[1]["message"].startswith("'A person swims breaststroke.' is outside what this model knows (coverage ")
    assert "nearest known actions: " in cov[1]["message"]
    assert cov[2]["non_english"] and "does not look like English" in cov[2]["message"]
    assert engine.coverage(prompts[1]) == cov[1]  # the cheap check is the same record


def test_a_model_without_vocabulary_never_warns_about_coverage(motionclr_module, small_model_file):
    engine = motionclr_module.Engine(str(small_model_file[0]))
    assert not engine.info["has_vocabulary"] and engine.known_actions == []
    c = engine.coverage("a person does a cartwheel")
    assert c == {**c, "checked": False, "score": None, "flagged": False, "warning": False, "message": "", "nearest": []}
    out = engine.generate("a person does a cartwheel", frames=20, steps=1, threads=1)
    assert out["coverage"][0]["warning"] is False


@pytest.mark.parametrize(
    "prompt, message",
    [
        ("", "prompt is empty"),
        (" \t ", "prompt is empty"),
        ("walk " * 300, "too long"),
        ("a person walks " * 11, "too long for the model"),
        # From Python a prompt is str (bytes are refused before the engine's own UTF-8 check,
        # which the C++ tests cover), per the hardening of the bindings (docs/inputs.md).
        (b"a person \xff\xfe walks", "got bytes"),
        ("a person \ud800 walks", "not valid Unicode text"),
        ("人が椅子に座る。", "does not look like English (it is written in a non-Latin script)"),
        (42, "got int"),
    ],
)
def test_bad_prompts_are_clear_errors(motionclr_module, vocab_model, prompt, message):
    engine = motionclr_module.Engine(str(vocab_model[0]))
    for call in (engine.coverage, lambda p: engine.generate(p, frames=20, steps=1)):
        with pytest.raises(motionclr_module.Error) as info:
            call(prompt)
        assert message in str(info.value)


def test_cli_warns_and_info_lists(vocab_model, small_model_file, tmp_path):
    if not CLI.exists():
        pytest.fail(f"{CLI} is missing: build first (bash native/tools/build.sh)")
    model = str(vocab_model[0])
    r = subprocess.run([str(CLI), "generate", "--model", model, "--prompt", "A person walks forward.", "--prompt",
                        "A person swims breaststroke.", "--frames", "20", "--steps", "1", "--threads", "1",
                        "--out", str(tmp_path / "t.npy")], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1, r.stderr
    assert warnings[0].startswith("warning: prompt 2 'A person swims breaststroke.' is outside what this model knows")
    assert (tmp_path / "t_1.npy").exists()  # still generated
    info = json.loads(subprocess.run([str(CLI), "info", "--model", model], capture_output=True, text=True).stdout)
    assert info["coverage"]["checked"] and "kick" in info["coverage"]["known_actions"]
    assert "run, then stand still" in info["coverage"]["known_sequences"]
    assert "known_actions" not in info["metadata"]
    r = subprocess.run([str(CLI), "info", "--model", str(small_model_file[0])], capture_output=True, text=True)
    assert json.loads(r.stdout)["coverage"] == {
        "checked": False,
        "note": "this model carries no vocabulary (no coverage check)",
    }


def test_tool_end_to_end_on_a_tiny_dataset(small_model_file, tmp_path, motionclr_module, minilm_path):
    """The one command: a dataset folder in, a model with a calibrated vocabulary out, doc updated."""
    (tmp_path / "bn-v2-test").mkdir()
    (tmp_path / "bn-v2-test" / "index.json").write_text(json.dumps(TINY_INDEX))
    doc = tmp_path / "coverage.md"
    doc.write_text(f"# Coverage\n\nbefore\n\n{tool.DOC_BEGIN}\nOLD-REPORT\n{tool.DOC_END}\n\nafter\n")
    out = tmp_path / "m.safetensors"
    tool.main(["--model", str(small_model_file[0]), "--dataset", str(tmp_path), "--out", str(out), "--doc", str(doc)])
    text = doc.read_text()
    assert "before" in text and "after" in text and "OLD-REPORT" not in text and "AUROC" in text
    engine = motionclr_module.Engine(str(out), str(minilm_path))
    assert engine.info["has_vocabulary"]
    assert -1.0 <= engine.info["coverage_threshold"] <= 1.0


# --- the committed model --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def default_engine(motionclr_module):
    if not DEFAULT_MODEL.exists():
        pytest.skip(f"{DEFAULT_MODEL} is missing")
    engine = motionclr_module.Engine(str(DEFAULT_MODEL))
    if not engine.info["has_vocabulary"]:
        pytest.skip(
            f"{DEFAULT_MODEL} carries no vocabulary: write it with python -m training.coverage --model "
            f"{DEFAULT_MODEL} --dataset .cache/dataset"
        )
    return engine


def test_default_model_separates_in_from_out_of_data(default_engine):
    inside = [default_engine.coverage(s) for s, _ in IN_DATA]
    outside = [default_engine.coverage(s) for s, _ in OUT_OF_DATA]
    auroc = tool.auroc([c["score"] for c in inside], [c["score"] for c in outside])
    passed = sum(not c["flagged"] for c in inside) / len(inside)
    flagged = sum(c["warning"] for c in outside) / len(outside)
    print(f"default model: AUROC {auroc:.3f}, in-data passed {passed:.0%}, out-of-data flagged {flagged:.0%}")
    assert len(inside) >= 40 and len(outside) >= 40
    assert auroc >= 0.95
    assert passed >= 0.9 and flagged >= 0.9
    assert all(not c["non_english"] for c in inside)


def test_default_model_keeps_the_side_a_prompt_names(default_engine):
    # The embedding alone puts these nearer the other side's captions (0.949 against 0.924 for the
    # left hand): the side rule of coverage_score.side_of decides. The adapter routes by these.
    for prompt, action in [
        ("A person waves their left hand.", "wave-left-hand"),
        ("someone puts up the right hand", "raise-up-right-hand"),
        ("A person walks sideways to their left.", "walk-left"),
        ("someone walking while turning to the left", "walk-turn-left+stand"),
    ]:
        c = default_engine.coverage(prompt)
        assert c["clause_actions"] == [action], prompt
        other = "right" if ref.side_of(prompt) == "left" else "left"
        assert all(other not in n["content"] for n in c["nearest"]), (prompt, c["nearest"])


def test_default_model_names_the_known_action(default_engine):
    c = default_engine.coverage("Somebody kicks something with his left foot.")
    assert not c["warning"] and c["nearest"][0]["content"] == "kick"
    c = default_engine.coverage("a person walks forward then does a cartwheel")
    assert c["flagged"] and c["clause"] == "does a cartwheel"


def test_routing_report_counts_the_side_rule(encoder):
    """training.coverage --routing on captions of the default model's data: the side rule routes the
    left-hand and sideways captions to their own action, which the embedding alone gets wrong."""
    vocab = tool.read_vocabulary(DEFAULT_MODEL) if DEFAULT_MODEL.exists() else None
    if vocab is None:
        pytest.skip(f"{DEFAULT_MODEL} is missing or carries no vocabulary")
    items = [{"split": "val", "content": content, "captions": [caption]} for caption, content in [
        ("A person waves their left hand.", "wave-left-hand"),
        ("someone puts up the right hand", "raise-up-right-hand"),
        ("A person walks sideways to their left.", "walk-left"),
        ("A person bows to someone in front of them.", "bow"),
        ("A person.", "walk"),  # names no action: left out
        ("a person runs, then stands still", "run+stand"),  # a sequence: left out
    ]] + [{"split": "train", "content": "kick", "captions": ["a man waves the left hand"]}]  # fmt: skip
    r = tool.routing_agreement(vocab, {"items": items}, encoder)
    assert r["captions"] == 4 and r["naming_a_side"] == 3
    assert r["side_rule"] == {"all": 1.0, "naming_a_side": 1.0}
    assert r["embedding_only"]["naming_a_side"] == 0.0 and r["embedding_only"]["all"] == 0.25
