"""Writes a model's vocabulary (what it knows) into its file, calibrates the coverage threshold.

    python -m training.coverage --model models/motionclr-default.safetensors \
        --dataset .cache/dataset [--out M2.safetensors] [--doc docs/coverage.md]
    python -m training.coverage --calibrate --model M.safetensors     # report only, no writing
    python -m training.coverage --routing --model M.safetensors --dataset .cache/dataset  # routing only

The vocabulary is the model's training captions cut into clauses (the way the engine cuts a
prompt: training/coverage_score.py), each clause labelled with the action (content) of its
segment, embedded with the engine's own text encoder (all-MiniLM-L6-v2, mean over the real tokens,
L2-normalised). Per action up to --per-action clauses are kept, chosen by farthest-point sampling
so the few stored rows spread over all the ways the data words that action, not over its most
frequent template. Stored in the model file:

- tensor `known_actions.embeddings` float16 [rows, 384] (unit vectors, grouped by action);
- metadata `known_actions` (JSON): encoder, threshold, and the actions as {content, phrase, rows:
  [begin, end), sequence}, phrase being the human name the CLI and the add-on show.

The threshold is calibrated on held-out sentences (training/coverage_sentences.py): AUROC of the
scores of in-data against out-of-data sentences, and the threshold with the best balanced accuracy
(midway between the two neighbouring scores). With --doc the calibration report replaces the part
of that file between the calibration markers. The file is rewritten atomically (a temporary file
in the same folder, flushed to disk, renamed over the target), so a crash leaves the old model.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import sys
import tempfile

import numpy as np

from training.coverage_score import Vocabulary, sentence_embeddings, side_of, split_clauses
from training.data.captions import is_bare_subject

TENSOR = "known_actions.embeddings"
METADATA = "known_actions"
ENCODER = "all-MiniLM-L6-v2 mean-pooled L2-normalised (32 tokens)"
FORMAT_VERSION = 1
# Groups whose captions describe one action, and the stop group (locomotion then standing), whose
# captions are cut at "then" like a prompt. Composition captions are used clause by clause too.
DOC_BEGIN = "<!-- calibration:begin (written by python -m training.coverage --doc) -->"
DOC_END = "<!-- calibration:end -->"

# The name an artist reads for each content label of the data.
ACTION_PHRASES = {
    "walk": "walk forward",
    "run": "run",
    "dash": "sprint",
    "walk-back": "walk backwards",
    "walk-left": "walk to the left",
    "walk-right": "walk to the right",
    "walk-turn-left": "walk and turn left",
    "walk-turn-right": "walk and turn right",
    "stand": "stand still",
    "bow": "bow",
    "bye": "wave goodbye",
    "byebye": "wave bye-bye (several times)",
    "guide": "point the way",
    "respond": "respond with a hand gesture",
    "call": "beckon someone over",
    "punch": "punch",
    "kick": "kick",
    "slash": "slash with a sword",
    "dance-short": "dance",
    "dance-long": "dance (long)",
    "wave-both-hands": "wave both hands",
    "wave-left-hand": "wave the left hand",
    "wave-right-hand": "wave the right hand",
    "raise-up-both-hands": "raise both hands",
    "raise-up-left-hand": "raise the left hand",
    "raise-up-right-hand": "raise the right hand",
}


def action_phrase(content: str) -> str:
    """'run+stand' -> 'run, then stand still'; an unknown label reads as itself."""
    parts = [ACTION_PHRASES.get(c, c.replace("-", " ")) for c in content.split("+")]
    return ", then ".join(parts)


def _action_order(content: str) -> tuple:
    """Single actions before sequences, each in ACTION_PHRASES' order (locomotion, standing,
    gestures, hands), so the lists the CLI and the add-on show read in groups."""
    known = list(ACTION_PHRASES)
    return (content.count("+"), [known.index(c) if c in known else len(known) for c in content.split("+")], content)


def find_dataset(path: pathlib.Path) -> pathlib.Path:
    """The index.json of a dataset folder, or of the newest bn-v* folder in a cache folder."""
    if (path / "index.json").is_file():
        return path / "index.json"
    found = sorted(path.glob("bn-v*/index.json"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise SystemExit(f"{path}: no index.json (and no bn-v*/index.json): build the dataset first")
    return found[-1]


def training_clauses(index: dict) -> dict[str, set[str]]:
    """content -> the distinct caption clauses of the training split that describe it.

    A caption of a k-action motion whose clauses number k gives clause i to action i; one that
    does not cut into k clauses ("runs and stops") stays whole under the joined label, as a
    sequence action; such compositions are skipped (their single actions are there anyway)."""
    out: dict[str, set[str]] = {}
    for item in index["items"]:
        if item.get("split") != "train":
            continue
        contents = item["content"].split("+")
        for caption in item["captions"]:
            if is_bare_subject(caption):  # "A person." names no action the prompt could be near
                continue
            clauses = split_clauses(caption)
            if len(clauses) == len(contents):
                pairs = zip(contents, clauses)
            elif item["group"] == "stop" or len(contents) == 1:
                pairs = [(item["content"], caption.strip().rstrip("."))]
            else:
                continue
            for content, clause in pairs:
                out.setdefault(content, set()).add(clause)
    return out


def _stable_order(texts: set[str]) -> list[str]:
    # A hash order is an arbitrary but fixed shuffle: the pool below is not biased to the
    # alphabetically first phrasings.
    return sorted(texts, key=lambda t: (hashlib.sha1(t.encode()).hexdigest(), t))


def farthest_points(x: np.ndarray, n: int) -> list[int]:
    """n rows of unit vectors x that spread out (greedy k-centre on cosine distance), starting
    from the row nearest the mean. Deterministic: ties go to the lower index."""
    if len(x) <= n:
        return list(range(len(x)))
    chosen = [int(np.argmax(x @ x.mean(0)))]
    dist = 1.0 - x @ x[chosen[0]]
    while len(chosen) < n:
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, 1.0 - x @ x[i])
    return sorted(chosen)


def build_vocabulary(index: dict, encoder, per_action: int = 48, pool: int = 256, log=print, clauses=None):
    """(embeddings float16 [rows, D], actions) from a dataset index (or from `clauses`, content ->
    set of clause texts, when given)."""
    clauses = training_clauses(index) if clauses is None else clauses
    rows, actions = [], []
    for content in sorted(clauses, key=_action_order):
        texts = _stable_order(clauses[content])[:pool]
        vectors = sentence_embeddings(encoder, texts)
        keep = farthest_points(vectors, per_action)
        begin = sum(len(r) for r in rows)
        rows.append(vectors[keep])
        actions.append(
            {
                "content": content,
                "phrase": action_phrase(content),
                "rows": [begin, begin + len(keep)],
                "sequence": "+" in content,
                "examples": [texts[i] for i in keep[:3]],
            }
        )
        log(f"  {content}: {len(clauses[content])} clauses, {len(keep)} kept")
    return np.concatenate(rows).astype(np.float16), actions


# --- calibration --------------------------------------------------------------------------------


def auroc(positive, negative) -> float:
    """Probability that a random in-data sentence scores above a random out-of-data one."""
    p = np.asarray(positive, np.float64)[:, None]
    n = np.asarray(negative, np.float64)[None, :]
    return float((p > n).mean() + 0.5 * (p == n).mean())


def choose_threshold(positive, negative, spread: float = 0.03) -> float:
    """The cut with the best balanced accuracy when each score is read as a normal spread of
    `spread` around its value: on 40-odd sentences a hard count would put the cut right against
    one outlier, while the spread puts it in the middle of the gap between the two groups."""
    from math import erf, sqrt

    def above(x, t):
        return 0.5 * (1.0 + erf((x - t) / (spread * sqrt(2.0))))

    best = None
    for t in np.arange(0.0, 1.0005, 0.001):
        value = np.mean([above(x, t) for x in positive]) + np.mean([1.0 - above(x, t) for x in negative])
        if best is None or value > best[0] + 1e-12:
            best = (value, float(t))
    return round(best[1], 3)


def nearest_agreement(inside: list) -> float:
    """Share of the one-action in-data sentences whose labelled action is among the nearest three."""
    hits = [any(c == label for c, _, _ in r["nearest"]) for _, label, r in inside if "," not in label]
    return float(np.mean(hits)) if hits else float("nan")


def calibrate(vocab: Vocabulary, encoder) -> dict:
    from training.coverage_sentences import IN_DATA, OUT_OF_DATA

    def embed(texts):
        return sentence_embeddings(encoder, texts)

    for s, _ in IN_DATA + OUT_OF_DATA:  # the engine refuses such prompts: it would never score them
        if "[UNK]" in encoder.tokenizer.tokenize(s):
            raise ValueError(f"calibration sentence {s!r} has words the text encoder cannot read")
    inside = [(s, label, vocab.score(s, embed)) for s, label in IN_DATA]
    outside = [(s, label, vocab.score(s, embed)) for s, label in OUT_OF_DATA]
    pos = [r["score"] for _, _, r in inside]
    neg = [r["score"] for _, _, r in outside]
    return {
        "auroc": auroc(pos, neg),
        "threshold": choose_threshold(pos, neg),
        "nearest_agreement": nearest_agreement(inside),
        "inside": inside,
        "outside": outside,
    }


def routing_agreement(vocab: Vocabulary, index: dict, encoder) -> dict:
    """How often a held-out caption of one action is routed to that action (some clause's best
    action is it), with the embedding alone and with the side rule (coverage_score.side_of): the
    action adapter and the new actions' guidance switch by this choice. Captions from the
    dataset's validation split, so crowd-written and not stored in the vocabulary."""
    import copy

    pairs = sorted({(c, it["content"]) for it in index["items"] if it.get("split") == "val"
                    and "+" not in it["content"] for c in it["captions"] if not is_bare_subject(c)})  # fmt: skip
    clauses = sorted({c for caption, _ in pairs for c in split_clauses(caption)})
    vectors = dict(zip(clauses, sentence_embeddings(encoder, clauses)))

    def embed(texts):
        return np.stack([vectors[t] for t in texts])

    blind = copy.copy(vocab)
    blind.sides = [None] * len(vocab.actions)
    sided = [side_of(caption) is not None for caption, _ in pairs]
    out = {"captions": len(pairs), "naming_a_side": int(sum(sided))}
    for name, v in (("embedding_only", blind), ("side_rule", vocab)):
        hits = [
            content in {a.split("+")[0] for a in v.score(caption, embed)["clause_actions"]}
            for caption, content in pairs
        ]
        out[name] = {
            "all": float(np.mean(hits)),
            "naming_a_side": float(np.mean([h for h, s in zip(hits, sided) if s])),
        }
    return out


def _histogram(scores, lo=0.0, hi=1.0, bins=20) -> list[int]:
    counts, _ = np.histogram(np.clip(scores, lo, hi - 1e-9), bins=bins, range=(lo, hi))
    return counts.tolist()


def report_markdown(cal: dict, model: str, dataset: str, vocab: Vocabulary) -> str:
    t = cal["threshold"]
    pos = np.array([r["score"] for _, _, r in cal["inside"]])
    neg = np.array([r["score"] for _, _, r in cal["outside"]])
    lines = [
        f"Model `{model}`, vocabulary from `{dataset}` ({len(vocab.embeddings)} stored clauses, "
        f"{len(vocab.actions)} actions). Command: `python -m training.coverage --model {model} --dataset "
        f"{dataset} --doc docs/coverage.md`.",
        "",
        f"- **AUROC {cal['auroc']:.3f}** ({len(pos)} in-data against {len(neg)} out-of-data sentences)",
        f"- **threshold {t:.3f}**: in-data flagged {int((pos < t).sum())}/{len(pos)}, "
        f"out-of-data passed {int((neg >= t).sum())}/{len(neg)}",
        f"- the labelled action is among the nearest three for {cal['nearest_agreement']:.0%} of the one-action "
        "in-data sentences",
        f"- in-data scores: min {pos.min():.3f}, median {np.median(pos):.3f}, max {pos.max():.3f}",
        f"- out-of-data scores: min {neg.min():.3f}, median {np.median(neg):.3f}, max {neg.max():.3f}",
        "",
        "Score distribution (count per bin of 0.05):",
        "",
        "| score | " + " | ".join(f"{b / 20:.2f}" for b in range(4, 20)) + " |",
        "|---|" + "---|" * 16,
        "| in-data | " + " | ".join(str(c) for c in _histogram(pos)[4:]) + " |",
        "| out-of-data | " + " | ".join(str(c) for c in _histogram(neg)[4:]) + " |",
        "",
        "(scores below 0.20 are counted in the 0.20 bin)",
        "",
        "| sentence | kind | score | worst clause | nearest known actions |",
        "|---|---|---|---|---|",
    ]
    rows = [(r["score"], "in", s, r) for s, _, r in cal["inside"]]
    rows += [(r["score"], "out", s, r) for s, _, r in cal["outside"]]
    for score, kind, sentence, r in sorted(rows, key=lambda x: x[0]):
        mark = " (flagged)" if score < t else ""
        lang = " (non-English)" if r["non_english"] else ""
        nearest = ", ".join(f"{p} {v:.2f}" for _, p, v in r["nearest"])
        lines.append(f"| {sentence} | {kind}{lang} | {score:.3f}{mark} | {r['clause']} | {nearest} |")
    return "\n".join(lines) + "\n"


def update_doc(doc: pathlib.Path, body: str) -> None:
    text = doc.read_text(encoding="utf-8")
    if DOC_BEGIN not in text or DOC_END not in text:
        raise SystemExit(f"{doc}: the calibration markers are missing ({DOC_BEGIN} ... {DOC_END})")
    head, rest = text.split(DOC_BEGIN, 1)
    _, tail = rest.split(DOC_END, 1)
    atomic_write_bytes(doc, (head + DOC_BEGIN + "\n" + body + DOC_END + tail).encode("utf-8"))


# --- model file ---------------------------------------------------------------------------------


def atomic_write(path: pathlib.Path, write) -> None:
    """write(temporary path) fills a temporary file in the target's folder; it is then flushed to
    disk and renamed over the target (os.replace is atomic on POSIX and Windows alike), so a
    reader sees the old file or the new one, whole, and a crash leaves the old one."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        # mkstemp makes the file private (0600), and a writer may replace it: the result gets the
        # old file's mode, else the usual one for a new file.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.exists() else 0o666 & ~umask)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    if hasattr(os, "O_DIRECTORY"):  # make the rename itself durable where folders can be synced
        dfd = os.open(path.parent, os.O_DIRECTORY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def atomic_write_bytes(path: pathlib.Path, data: bytes) -> None:
    atomic_write(path, lambda tmp: pathlib.Path(tmp).write_bytes(data))


def vocabulary_metadata(actions: list[dict], threshold: float, dataset: str, per_action: int) -> str:
    return json.dumps(
        {
            "version": FORMAT_VERSION,
            "encoder": ENCODER,
            "threshold": threshold,
            "dataset": dataset,
            "per_action": per_action,
            "actions": actions,
        },
        separators=(",", ":"),
    )


def read_model(path: pathlib.Path) -> tuple[dict, dict]:
    """(tensors, metadata) of a safetensors file, tensors in their stored dtypes (bf16 included)."""
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = dict(f.metadata() or {})
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    if meta.get("format") != "motionclr":
        raise SystemExit(f"{path}: not a MotionCLR model file (format={meta.get('format')!r})")
    return tensors, meta


def read_vocabulary(path: pathlib.Path) -> Vocabulary | None:
    tensors, meta = read_model(path)
    if METADATA not in meta or TENSOR not in tensors:
        return None
    info = json.loads(meta[METADATA])
    return Vocabulary(tensors[TENSOR].float().numpy(), info["actions"], info["threshold"])


def write_model(path: pathlib.Path, tensors: dict, meta: dict) -> None:
    from safetensors.torch import save_file

    atomic_write(path, lambda tmp: save_file({k: v.contiguous() for k, v in tensors.items()}, tmp, metadata=meta))


def with_vocabulary(tensors: dict, meta: dict, embeddings: np.ndarray, metadata_json: str) -> tuple[dict, dict]:
    import torch

    tensors = {k: v for k, v in tensors.items() if not k.startswith("known_actions.")}
    tensors[TENSOR] = torch.from_numpy(np.ascontiguousarray(embeddings, np.float16))
    meta = dict(meta)
    meta[METADATA] = metadata_json
    return tensors, meta


def make_vocabulary(dataset: pathlib.Path, per_action: int = 48, log=print):
    """Everything the model file needs, calibrated: (embeddings f16, metadata JSON, calibration)."""
    import torch

    from training.model.text_encoders import MiniLMEncoder

    torch.set_num_threads(max(1, min(4, os.cpu_count() or 1)))
    index_path = find_dataset(dataset)
    index = json.loads(index_path.read_text())
    encoder = MiniLMEncoder()
    log(f"vocabulary from {index_path} ({index.get('version')})")
    embeddings, actions = build_vocabulary(index, encoder, per_action, log=log)
    provisional = Vocabulary(embeddings.astype(np.float32), actions, 0.0)
    cal = calibrate(provisional, encoder)
    provisional.threshold = cal["threshold"]
    name = f"{index_path.parent.name} ({index.get('version')}, train split)"
    return embeddings, vocabulary_metadata(actions, cal["threshold"], name, per_action), cal, provisional


def print_calibration(cal: dict) -> None:
    t = cal["threshold"]
    print(f"AUROC {cal['auroc']:.3f}, threshold {t:.3f}, labelled action among the nearest three: "
          f"{cal['nearest_agreement']:.0%} of the one-action in-data sentences")  # fmt: skip
    for title, rows in (("in-data", cal["inside"]), ("out-of-data", cal["outside"])):
        scores = np.array([r["score"] for _, _, r in rows])
        print(f"{title}: {len(scores)} sentences, scores min {scores.min():.3f} median {np.median(scores):.3f} "
              f"max {scores.max():.3f}; histogram 0.00..1.00 by 0.05: {_histogram(scores)}")  # fmt: skip
        for s, _, r in sorted(rows, key=lambda x: x[2]["score"]):
            flag = "FLAGGED" if r["score"] < t else "ok     "
            lang = " [non-English]" if r["non_english"] else ""
            print(f"  {r['score']:.3f} {flag} {s}{lang}  (nearest: {r['nearest'][0][1]})")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=pathlib.Path, required=True)
    p.add_argument(
        "--dataset", type=pathlib.Path, help="dataset folder (bn-v*) or the cache folder above it (its newest)"
    )
    p.add_argument("--out", type=pathlib.Path, help="where to write the model with its vocabulary (default: --model)")
    p.add_argument("--per-action", type=int, default=48)
    p.add_argument(
        "--calibrate", action="store_true", help="only score the calibration sentences on the model's vocabulary"
    )
    p.add_argument("--doc", type=pathlib.Path, help="write the calibration report into this markdown file")  # fmt: skip
    p.add_argument("--routing", action="store_true",
                   help="only report how often --dataset's validation captions are routed to their own action")  # fmt: skip
    a = p.parse_args(argv)
    if a.routing:
        import torch

        from training.model.text_encoders import MiniLMEncoder

        if a.dataset is None:
            p.error("--routing needs --dataset (the captions it routes)")
        torch.set_num_threads(max(1, min(4, os.cpu_count() or 1)))
        vocab = read_vocabulary(a.model)
        if vocab is None:
            raise SystemExit(f"{a.model}: carries no vocabulary (write one with --dataset)")
        r = routing_agreement(vocab, json.loads(find_dataset(a.dataset).read_text()), MiniLMEncoder())
        for name in ("embedding_only", "side_rule"):
            print(f"{name.replace('_', ' '):15s} routed to their own action: {r[name]['all']:.3f} of "
                  f"{r['captions']} validation captions, {r[name]['naming_a_side']:.3f} of the {r['naming_a_side']} naming a side")  # fmt: skip
        print(json.dumps(r))
        return
    if a.calibrate:
        import torch

        from training.model.text_encoders import MiniLMEncoder

        torch.set_num_threads(max(1, min(4, os.cpu_count() or 1)))
        vocab = read_vocabulary(a.model)
        if vocab is None:
            raise SystemExit(f"{a.model}: carries no vocabulary (write one with --dataset)")
        cal = calibrate(vocab, MiniLMEncoder())
        cal["threshold"] = vocab.threshold  # report against the threshold the file applies
        print_calibration(cal)
        if a.doc:
            dataset = json.loads(read_model(a.model)[1][METADATA]).get("dataset", "?")
            update_doc(a.doc, report_markdown(cal, str(a.model), dataset, vocab))
        return
    if a.dataset is None:
        p.error("--dataset is required to build a vocabulary (or pass --calibrate)")
    if a.per_action < 1:
        p.error("--per-action must be at least 1")
    tensors, meta = read_model(a.model)  # fail on a bad model before the slow part
    embeddings, metadata_json, cal, vocab = make_vocabulary(a.dataset, a.per_action)
    print_calibration(cal)
    out = a.out or a.model
    write_model(out, *with_vocabulary(tensors, meta, embeddings, metadata_json))
    print(f"wrote {out}: {len(embeddings)} clauses of {len(vocab.actions)} actions, threshold {cal['threshold']:.3f}")
    if a.doc:
        update_doc(a.doc, report_markdown(cal, str(a.model), str(a.dataset), vocab))
        print(f"updated {a.doc}")
    if cal["auroc"] < 0.95:
        print(f"warning: AUROC {cal['auroc']:.3f} is below 0.95: the check separates poorly", file=sys.stderr)


if __name__ == "__main__":
    main()
