"""The text-motion evaluator (training/eval) and the evaluation command line (training/evaluate.py).

Metric unit tests run anywhere. The sanity tests use the committed models/evaluator.safetensors on
real validation motions: those of the dataset cache when it has been built, else a few clips
streamed from the shared archive (then not all held out, which only makes the check easier).
"""

import json
import pathlib

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from training.eval import metrics  # noqa: E402
from training.eval.model import DEFAULT_PATH, Evaluator, EvaluatorConfig, eval_length, load_evaluator  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[2]
ARCHIVE = REPO.parent / "shared" / "data" / "bandai-namco" / "bandai-namco-train.tar.xz"


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One torch thread: on a busy shared machine more threads are slower, not faster."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# -- metrics ------------------------------------------------------------------------------------------
def test_fid_of_a_set_with_itself_is_zero():
    x = np.random.default_rng(0).normal(size=(400, 16))
    assert abs(metrics.fid(x, x)) < 1e-6
    # a pure shift adds exactly its squared length
    assert metrics.fid(x, x + 0.5) == pytest.approx(16 * 0.25, rel=1e-6)
    # with fewer samples than dimensions (singular covariances) it must still be finite
    assert np.isfinite(metrics.fid(x[:8], x[8:16]))


def test_r_precision_perfect_and_distance_metrics():
    rng = np.random.default_rng(1)
    emb = rng.normal(size=(96, 8))
    assert np.allclose(metrics.r_precision(emb, emb), 1.0)
    assert metrics.matching_distance(emb, emb) == pytest.approx(0.0, abs=1e-9)
    d = metrics.distance_matrix(emb[:5], emb[5:9])
    assert np.allclose(d, np.linalg.norm(emb[:5, None] - emb[None, 5:9], axis=-1))
    pts = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert metrics.diversity(pts) == pytest.approx(5.0)
    assert metrics.multimodality([pts, pts * 2]) == pytest.approx(7.5)


def _feet_walk(frames: int, step: float, height: float) -> np.ndarray:
    """Joints with every joint at `height` and the whole body moving `step` metres a frame along X."""
    j = np.zeros((frames, 22, 3))
    j[..., 1] = height
    j[..., 0] = np.arange(frames)[:, None] * step
    return j


def test_foot_skate_sliding_and_static():
    assert metrics.foot_skate(_feet_walk(50, 0.03, 0.01)) == 1.0  # on the floor, 3 cm a frame
    assert metrics.foot_skate(_feet_walk(50, 0.0, 0.01)) == 0.0  # on the floor, still
    assert metrics.foot_skate(_feet_walk(50, 0.03, 0.20)) == 0.0  # in the air: moving is fine
    assert metrics.foot_skate(_feet_walk(50, 0.02, 0.01)) == 0.0  # below the speed threshold
    # pooled over motions: one sliding and one static motion of equal length -> one half
    assert metrics.foot_skate([_feet_walk(50, 0.03, 0.01), _feet_walk(50, 0.0, 0.01)]) == 0.5


def test_floor_penetration_and_jitter():
    j = _feet_walk(10, 0.01, 0.5)
    assert metrics.floor_penetration(j) == 0.0
    j[:5, 3, 1] = -0.02  # 2 cm under the floor in half the frames
    assert metrics.floor_penetration(j) == pytest.approx(1.0)
    assert metrics.jitter(_feet_walk(10, 0.05, 0.5)) == pytest.approx(0.0, abs=1e-9)  # constant velocity
    k = np.zeros((3, 22, 3))
    k[1, :, 0] = 0.01  # one bump: second difference 0.02 m at the middle frame
    assert metrics.jitter(k) == pytest.approx(0.02 * 400)


# -- evaluator network --------------------------------------------------------------------------------
def test_embeddings_ignore_padding():
    torch.manual_seed(0)
    model = Evaluator(EvaluatorConfig()).eval()
    rng = np.random.default_rng(0)
    motions = [rng.normal(size=(n, 263)).astype(np.float32) for n in (40, 196, 83, 120)]
    together = model.embed_motions(motions)
    alone = np.concatenate([model.embed_motions([m]) for m in motions])
    assert np.abs(together - alone).max() < 1e-5
    assert np.allclose(np.linalg.norm(together, axis=1), 1.0, atol=1e-5)
    assert eval_length(83) == 80 and eval_length(500) == 196


@pytest.fixture(scope="module")
def evaluator():
    if not DEFAULT_PATH.is_file():
        pytest.fail(f"{DEFAULT_PATH} is missing (python -m training.eval.train_evaluator writes it)")
    model, meta = load_evaluator(DEFAULT_PATH)
    assert DEFAULT_PATH.stat().st_size < 5_000_000
    return model, meta


def _validation_clips(tmp_path_factory):
    """(clips, minimum top-1, minimum top-3) for the R-precision check.

    The evaluator was trained on the bn-v1 captions (three templates per label). With the bn-v3
    captions (fragments, -ing forms, many more verbs and subjects; docs/training.md) it reads
    the text less sharply: the cache's validation split measures 0.61 / 0.83 on these 256 clips
    (0.90 / 0.998 with bn-v1), and the archive's first 64 clips, mostly four actions (bow, bye,
    byebye, dash) in 15 styles each, 0.29 / 0.55 (0.47 / 0.81): still 9 and 6 times chance. The
    floors keep a margin under those; retraining the evaluator on bn-v3 is the fix that raises
    them again (docs/evaluation.md).
    """
    from training.eval.clips import cache_clips, extract_sample, folder_clips, subset

    built = sorted((REPO / ".cache" / "dataset").glob("bn-*/index.json"))
    if built:
        # 256 of the 742 validation clips (8 batches of 32): enough for both checks, and quick.
        return subset(cache_clips(built[-1].parent, "val"), 256), 0.5, 0.72
    if not ARCHIVE.exists():
        pytest.skip(f"no dataset cache and no shared archive at {ARCHIVE} (../shared is absent)")
    sample = extract_sample(ARCHIVE, tmp_path_factory.mktemp("bn-sample"), 64)
    return folder_clips(sample), 0.2, 0.42


def test_r_precision_far_above_chance_and_chance_when_shuffled(evaluator, tmp_path_factory):
    model, _ = evaluator
    clips, min_top1, min_top3 = _validation_clips(tmp_path_factory)
    assert len(clips) >= 32
    text = model.embed_texts([c.caption for c in clips])
    motion = model.embed_motions([c.features for c in clips])
    rp = metrics.r_precision(text, motion, batch=32, repeats=10)
    print(f"{len(clips)} clips: R-precision {rp}")
    chance = metrics.chance_r_precision(32)
    assert rp[0] > min_top1 and rp[2] > min_top3, rp
    # Shuffled captions: averaged over 20 permutations the expected value is chance (k/32).
    rng = np.random.default_rng(0)
    shuffled = np.mean(
        [metrics.r_precision(text[rng.permutation(len(text))], motion, 32, 3, 1, s) for s in range(20)], 0
    )
    print(f"shuffled captions: {shuffled} (chance {chance})")
    margin = 3.5 * np.sqrt(chance * (1 - chance) / (len(clips) // 32 * 32 * 20)) + 0.01
    assert np.all(np.abs(shuffled - chance) < margin), (shuffled, chance, margin)


# -- command line -------------------------------------------------------------------------------------
def test_evaluate_cli_end_to_end(evaluator, small_model_file, tmp_path, capsys):
    """A random small model on a few real clips: runs, and prints one JSON line with every metric."""
    if not ARCHIVE.exists():
        pytest.skip(f"the shared archive {ARCHIVE} is absent (../shared)")
    from training import evaluate
    from training.eval.clips import extract_sample

    sample = extract_sample(ARCHIVE, tmp_path / "bn", 6)
    argv = ["--model", str(small_model_file[0]), "--data", str(sample), "--max-clips", "6", "--mm-captions", "2",
            "--mm-repeats", "2", "--steps", "2", "--threads", "1", "--out", str(tmp_path / "details.json")]  # fmt: skip
    assert evaluate.main(argv) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    result = json.loads(last)
    keys = {"r_precision_top1", "r_precision_top2", "r_precision_top3", "fid", "diversity", "multimodality",
            "mm_distance", "foot_skate", "floor_penetration", "jitter"}  # fmt: skip
    assert set(result) == {"real", "generated"}
    for part in result.values():
        assert keys <= set(part)
        assert part["count"] == 6
        assert 0.0 <= part["foot_skate"] <= 1.0
    assert result["real"]["floor_penetration"] == 0.0  # real clips stand on the floor by construction
    assert json.loads((tmp_path / "details.json").read_text())["backend"] in ("engine", "torch")
