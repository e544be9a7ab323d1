"""Fine-tunes a model on new motion data, mixing in its original data so the old actions stay.

    python -m training.finetune --data DATASET[:SHARE] [--data DATASET[:SHARE] ...] [--from M] --out M2
        [--cpu-minutes N] [--max-minutes N] [--original DATASET] [--original-share 0.5] [--steps 1500]
        [--batch-size 32] [--lr 1e-4] [--warmup 100] [--ema-decay D] [--config FILE] [--run-dir DIR] [--threads N]
        [--new-balance 0.25] [--new-guidance 2.5] [--teacher M] [--teacher-loss 2]
        [--no-eval] [--eval-clips 128] [--licence NAME=TEXT]

DATASET is a dataset folder in the trainer's cached format: one written by training.import_mocap
(a motion-capture library) or by training.data.build_dataset. M is the model to continue from
(default: the bundled models/motionclr-default.safetensors); its weights, its normalisation and its
architecture are kept.

Mixture: every batch is drawn from the sources at fixed shares, whatever their sizes. The
original data (--original; default: the Bandai-Namco cache, .cache/dataset, built when missing)
takes --original-share (default 0.5); a new dataset given as DATASET:SHARE takes that share; the
new datasets without one share what is left in proportion to their training motions. The shares
must sum to 1. Within the original, motions are drawn with --config's data.balance when it has
one (the bundled model's language configs balance the Bandai groups); within a new dataset,
per action: an imported library's windows are grouped by the first action of their caption
("cmu-iclone:jump", training.import_mocap), and each action gets a share proportional to its
number of windows ** --new-balance (default 0.25: three jump windows beside thirty walks are
drawn about half as often as the walks, not a tenth; 1 draws every window alike). The mixing is
data.kind "mixture" of the training config (training/data/datasets.py, MixtureDataset): the run is an ordinary training run (training/trainer.py, the train section of
--config, default training/configs/default.json, with --steps, --lr, --warmup, --batch-size) with
its own learning-rate schedule (linear warm-up, cosine decay over --steps), started from M's
weights; M2 holds the exponential average of the weights (--ema-decay, default --config's), which
starts at M's with its full decay. The draws per source are counted and written into M2.

--cpu-minutes N stops the training of one sitting after N minutes of process CPU time (all its
threads; a budget a busy machine does not skew), --max-minutes N after N minutes of wall time.
The progress bar shows the step, the loss, the ETA of the whole schedule and the budget left.
The run lives in --run-dir (default runs/finetune/<name of M2>, git-ignored) with a resumable
checkpoint: rerunning the same command continues where the last sitting stopped, and each sitting
writes M2 from the weights so far. Another fine-tune (other base, sources, shares or schedule) on
the same run folder is refused.

Before the first sitting and after the last, unless --no-eval, the model is evaluated on every
source's validation split with our evaluator (training.evaluate: R-precision, FID, matching
distance, foot skate) and with the language probe (training.eval.probe, which needs the native
engine); a table compares the two. The output file carries the model card in its metadata
(license, attribution, model_name, train_steps, finetune: base model, sources with licences and
shares, steps, the draws per source; evaluation) and the vocabulary for the coverage warning:
the base model's, with the new sources' training clauses added (training/coverage.py). A model
card in markdown is written beside it (M2 with the suffix .md).

Licences: a source's licence is the one its index states (training.import_mocap --licence), the
Bandai-Namco dataset's (CC BY-NC 4.0) for a Bandai-Namco build, or --licence NAME=TEXT. A model
trained on any non-commercial source, or fine-tuned from a non-commercial model, stays bound by
that licence (CC BY-NC 4.0 for the bundled model), whatever the new data's licence allows.

A base with an action adapter (the bundled model; docs/training.md "An action adapter") is taught
through its adapter only: `train.new_only` trains the adapter's FFN channels and output layer and
keeps every other weight bit for bit, and every sample of the original data also regresses onto
the teacher's prediction (the teacher term, --teacher-loss, default 2), so the old actions stay
as they were. The teacher (--teacher) is by default the first weights of the base's lineage:
the base itself, or for a fine-tuned base the model its own fine-tune learnt from (recorded in
its metadata, found beside it or as the bundled model), so a chain of sittings keeps pulling the
old actions back to the bundled model's answers rather than drifting a little with each. The
new takes join the adapter's actions unless the base's own actions already cover their captions
(a CMU walk stays a walk for the base), so a prompt the base already did with its adapter off
runs exactly the base, its edits included. A clause of the new captions that restates a base action in
other words ("a man dances", "someone punches") is left out of the new takes' vocabulary, so
those words keep the base's action and guidance. A library the base was already fine-tuned on
has its takes rebuilt from the data (a later sitting), not added twice. The default --lr is
then 4e-4 (only the adapter trains) and the default --config the adapter's own recipe (its
Bandai group balance).

Guidance: the prompts of the new data's actions (the takes routed to the adapter; for a base
without one, every new take) run at --new-guidance (default 2.5) when a request names no
guidance, through the file's `action_guidance` metadata, which the engine reads per prompt;
every other prompt keeps the base's default (1.25 for the bundled model). New actions learnt
from a few takes come out far more often with the stronger guidance; the base's prompts keep
the guidance their targets were measured at. `--new-guidance model` writes none.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_MODEL = REPO / "models" / "motionclr-default.safetensors"
DEFAULT_CONFIG = REPO / "training" / "configs" / "default.json"
# A base with an action adapter keeps the group balance its adapter was trained with.
ADAPTER_CONFIG = REPO / "training" / "configs" / "language-grown-ffn8-adapter-output-mix.json"
MINILM = REPO / "models" / "minilm-l6-v2.safetensors"
SETTINGS = "finetune.json"  # in the run folder: what this fine-tune is (a rerun must match it)
STATE = "finetune-state.json"  # in the run folder: training minutes so far, the evaluations


def log(msg: str) -> None:
    print(msg, flush=True)


def _sha256(path: pathlib.Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_meta(path: pathlib.Path) -> dict:
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = dict(f.metadata() or {})
    if meta.get("format") != "motionclr":
        raise SystemExit(f"{path}: not a MotionCLR model file")
    return meta


def is_non_commercial(text: str | None) -> bool:
    t = (text or "").lower()
    return "by-nc" in t or "non-commercial" in t or "noncommercial" in t


NC_PREFIX = "CC BY-NC 4.0: non-commercial use only (fine-tuned from weights under "
FREE_PREFIX = "bound by the licences of its data and base model ("


def root_licence(licence: str | None) -> str | None:
    """The licence of the first model of a fine-tune lineage, from a fine-tuned file's own licence
    text (combined_licence's): a fine-tune of a fine-tune names the original weights once rather
    than nesting the whole history."""
    while licence and licence.startswith(NC_PREFIX):
        licence = licence[len(NC_PREFIX) :].split("; data: ", 1)[0]
    while licence and licence.startswith(FREE_PREFIX) and "; base: " in licence:
        licence = licence.split("; base: ", 1)[1][:-1]
    return licence


def combined_licence(base_licence: str | None, sources: list) -> str:
    """The licence the fine-tuned weights are bound by: the strictest of the base model's and the
    sources'. Weights trained on CC BY-NC data (or continued from CC BY-NC weights) stay CC BY-NC.
    The base's licence is named as its lineage's first model's (root_licence)."""
    parts = list(dict.fromkeys(f"{s['name']}: {s['licence']}" for s in sources))
    root = root_licence(base_licence)
    if is_non_commercial(base_licence) or any(is_non_commercial(s["licence"]) for s in sources):
        return NC_PREFIX + (root or "?") + "; data: " + "; ".join(parts) + ")"
    return FREE_PREFIX + "; ".join(parts) + f"; base: {root})"


def licence_and_attribution(base_meta: dict, sources: list) -> tuple[str, str]:
    """The fine-tuned file's license and attribution metadata (each source named once, however
    many sittings it was trained in)."""
    attribution = base_meta["attribution"].split("; ") if base_meta.get("attribution") else []
    attribution += [f"{s['name']}: {s['licence']}" for s in sources if s["role"] == "new"]
    return combined_licence(base_meta.get("license"), sources), "; ".join(dict.fromkeys(attribution))


def parse_licences(values: list) -> dict:
    out = {}
    for v in values or []:
        name, sep, text = v.partition("=")
        if not sep or not name or not text:
            raise SystemExit(f"--licence {v!r}: expected NAME=TEXT")
        out[name] = text
    return out


def parse_data(value: str) -> tuple[pathlib.Path, float | None]:
    """--data DIR or DIR:SHARE (the share of every batch drawn from DIR)."""
    head, sep, tail = value.rpartition(":")
    if sep and head:
        try:
            share = float(tail)
        except ValueError:
            share = None  # a colon that is part of the path
        else:
            if not 0.0 < share < 1.0:
                raise SystemExit(f"--data {value!r}: the share must be between 0 and 1 (exclusive)")
            return pathlib.Path(head), share
    return pathlib.Path(value), None


def assign_shares(original_share: float, stated: list, sizes: list) -> list:
    """Shares of [original, *new]: the original's; a new source's stated share, or else its part
    of what is left, in proportion to its training motions. They sum to 1 (else SystemExit)."""
    if not 0.0 < original_share < 1.0:
        raise SystemExit(f"--original-share must be between 0 and 1 (exclusive), got {original_share}")
    left = 1.0 - original_share - sum(s for s in stated if s is not None)
    open_sizes = sum(n for s, n in zip(stated, sizes) if s is None)
    if left < -1e-9 or (open_sizes and left <= 1e-9):
        raise SystemExit(f"the shares leave {left:.3g} of each batch for the new data without a stated share: "
                         "lower --original-share or the --data shares")  # fmt: skip
    if not open_sizes and abs(left) > 1e-6:
        total = 1.0 - left
        raise SystemExit(f"--original-share and the --data shares sum to {total:.6g}, not 1")
    shares = [original_share] + [s if s is not None else left * n / open_sizes for s, n in zip(stated, sizes)]
    shares = [round(x, 6) for x in shares]
    shares[-1] = round(1.0 - sum(shares[:-1]), 6)  # an exact sum of 1
    return shares


def plan_sources(args) -> list:
    """[{name, root, share, licence, train_motions, version, role, balance}] with the original first."""
    from training.config import load_config
    from training.data.datasets import dataset_info

    if args.original is None:
        from training.data.build_dataset import build, default_source

        log("original data: the Bandai-Namco cache (.cache/dataset; built now if missing)")
        original = build(default_source(), REPO / ".cache" / "dataset")
    else:
        original = args.original
    new = [parse_data(v) for v in args.data]
    infos = []
    for root in [pathlib.Path(original), *(r for r, _ in new)]:
        if not (root / "index.json").is_file():
            raise SystemExit(f"{root}: not a dataset folder (no index.json); import one with training.import_mocap")
        infos.append(dataset_info(root.resolve()))
    names = [i["name"] for i in infos]
    if len(set(names)) != len(names):
        raise SystemExit(f"two sources share a name ({names}): datasets need distinct names")
    licences = parse_licences(args.licence)
    unknown = set(licences) - set(names)
    if unknown:
        raise SystemExit(f"--licence names {sorted(unknown)}, which are not sources ({names})")
    for info in infos:
        info["licence"] = licences.get(info["name"], info["licence"])
        if not info["licence"]:
            raise SystemExit(f"{info['root']}: the dataset states no licence; give it with --licence "
                             f"{info['name']}=TEXT (the model card must name every source's licence)")  # fmt: skip
        if info["train_motions"] == 0:
            raise SystemExit(f"{info['root']}: no training motions")
    shares = assign_shares(args.original_share, [s for _, s in new], [i["train_motions"] for i in infos[1:]])
    # The original keeps the group balance of --config (the bundled model's language configs
    # balance the Bandai groups); a new source is balanced over its actions (--new-balance).
    balance = load_config(args.config or default_config(args.base)).data.balance
    if not 0.0 <= args.new_balance <= 1.0:
        raise SystemExit(f"--new-balance must be between 0 and 1, got {args.new_balance}")
    per_action = {"power": args.new_balance, "fixed": {}}
    for k, (info, share) in enumerate(zip(infos, shares)):
        info["share"] = share
        info["role"] = "original" if k == 0 else "new"
        if k == 0:
            info["balance"] = dataclasses.asdict(balance) if balance is not None else None
        else:
            info["balance"] = per_action
    return infos


def has_adapter(base: pathlib.Path) -> bool:
    return bool(json.loads(_read_meta(base)["config"]).get("adapter_from"))


def default_config(base: pathlib.Path) -> pathlib.Path:
    """--config when none is given: the adapter's own recipe for a base with one."""
    return ADAPTER_CONFIG if has_adapter(base) else DEFAULT_CONFIG


def original_groups(root: pathlib.Path) -> list:
    """The sampling groups of a dataset's training motions (as training/data/datasets.py reads them)."""
    from training.data.datasets import item_groups

    items = json.loads((pathlib.Path(root) / "index.json").read_text())["items"]
    return sorted(set(item_groups([it for it in items if it["split"] == "train"])))


def first_weights(base: pathlib.Path, meta: dict | None = None) -> pathlib.Path:
    """The model a fine-tune lineage started from: for a fine-tuned base, the teacher it recorded
    (or, for files that record none, its own base, followed back), found by sha256 beside the base
    or as the bundled model; the base itself when it is not a fine-tune or the file is not found.

    Why: with each sitting's own base as the teacher, the old actions drift a little with every
    sitting of a chain (session 20: five chained sittings took the probe's punch from 0.67 to 0.44);
    against the first weights they are pulled back to where they started."""
    meta = _read_meta(base) if meta is None else meta
    ft = json.loads(meta.get("finetune") or "null")
    if not ft:
        return base
    want = ft.get("teacher") or ft["base"]
    for candidate in (base.parent / want["file"], DEFAULT_MODEL):
        if candidate.is_file() and candidate.resolve() != base.resolve() and _sha256(candidate) == want["sha256"]:
            return candidate.resolve() if "teacher" in ft else first_weights(candidate.resolve())
    log(
        f"  note: {base.name} was fine-tuned from {want['file']} (sha256 {want['sha256'][:12]}), not found beside "
        f"it or as the bundled model, so the teacher is {base.name} itself (--teacher to name the first weights)"
    )
    return base


def adapter_train(train: dict, teacher: pathlib.Path, sources: list, teacher_loss: float) -> dict:
    """The train section for a base with an action adapter: only the adapter trains, and the
    original data's samples keep the teacher's answers (the teacher term on all its groups):
    the first weights of the lineage (first_weights, or --teacher)."""
    new_groups = {g for s in sources[1:] for g in original_groups(s["root"])}
    keep = [g for g in original_groups(sources[0]["root"]) if g not in new_groups]
    return train | {
        "new_only": True, "frozen": [], "teacher": str(teacher), "teacher_loss": teacher_loss,
        "teacher_groups": keep, "teacher_pose_groups": [], "teacher_edits": 0,
        "second_teacher": None, "second_teacher_groups": [], "second_teacher_loss": None,
    }  # fmt: skip


def make_config(base: pathlib.Path, sources: list, args):
    """The training config of the fine-tune: the base file's network, a mixture of the sources
    normalised with the base's mean/std, the train section of --config with the fine-tune's
    schedule (for a base with an adapter: the adapter's channels only, under the base as
    teacher), the base's default guidance."""
    from training.config import TrainingConfig, load_config

    meta = _read_meta(base)
    train = dict(load_config(args.config).to_dict()["train"])
    train.update(steps=args.steps, lr=args.lr, warmup=args.warmup, seed=args.seed)
    if has_adapter(base):
        train = adapter_train(train, args.teacher, sources, args.teacher_loss)
    if args.ema_decay is not None:
        train["ema_decay"] = args.ema_decay
    if args.batch_size:
        train["batch_size"] = args.batch_size
    train["micro_batches"] = min(train.get("micro_batches", 4), train["batch_size"])
    d = {
        "name": args.name,
        "model": json.loads(meta["config"]),
        "data": {
            "kind": "mixture",
            "stats": str(base),
            "sources": [
                {"root": s["root"], "share": s["share"], "name": s["name"], "licence": s["licence"]}
                | ({"balance": s["balance"]} if s["balance"] else {})
                for s in sources
            ],
        },  # fmt: skip
        "train": train,
    }
    if "default_guidance" in meta:
        d["sampling"] = {"guidance": float(meta["default_guidance"])}
    return TrainingConfig.from_dict(d)


# --- evaluation ----------------------------------------------------------------------------------


def engine_env(model: pathlib.Path) -> None:
    """The native engine finds its text encoder beside the model; point it at the repository's
    converted one for a model written elsewhere."""
    if not (model.parent / MINILM.name).exists() and MINILM.exists():
        os.environ.setdefault("MOTIONCLR_TEXT_ENCODER", str(MINILM))


MIN_EVAL_CLIPS = 8


def evaluate(model: pathlib.Path, sources: list, args) -> dict:
    """Evaluator metrics on every source's validation split, and the probe."""
    from training.eval.evaluation import run
    from training.evaluate import build_parser

    engine_env(model)
    out = {"model": str(model), "datasets": {}}
    t0 = time.time()
    for s in sources:
        items = json.loads((pathlib.Path(s["root"]) / "index.json").read_text())["items"]
        n_val = sum(1 for it in items if it["split"] == "val" and it["length"] >= 40)
        if n_val < MIN_EVAL_CLIPS:  # the statistics (FID's covariances above all) need a few clips
            out["datasets"][s["name"]] = {"error": f"{n_val} validation clips (fewer than {MIN_EVAL_CLIPS})"}
            log(f"  {s['name']}: not evaluated ({n_val} validation clips, fewer than {MIN_EVAL_CLIPS})")
            continue
        log(f"  evaluating {model.name} on {s['name']} (validation split, up to {args.eval_clips} clips) ...")
        ev = build_parser().parse_args(["--model", str(model), "--dataset", s["root"], "--max-clips",
                                        str(args.eval_clips), "--threads", str(args.threads or 2),
                                        "--mm-captions", "0"])  # fmt: skip
        try:
            res = run(ev)
        except SystemExit as exc:  # too few validation clips
            out["datasets"][s["name"]] = {"error": str(exc)}
            log(f"  {s['name']}: not evaluated ({exc})")
            continue
        out["datasets"][s["name"]] = {"real": res["real"], "generated": res["generated"]}
    log(f"  probe of {model.name} ...")
    try:
        from training.eval.probe import run_probe

        p = run_probe(model, args.threads or 2)
        out["probe"] = {k: v for k, v in p.items() if k != "results"}
    except (SystemExit, ImportError, RuntimeError) as exc:
        out["probe"] = {"error": str(exc)}
        log(f"  probe skipped: {exc}")
    out["seconds"] = round(time.time() - t0, 1)
    return out


COLUMNS = [("r_precision_top3", "R@3"), ("fid", "FID"), ("mm_distance", "MM-dist"), ("foot_skate", "skate")]


def eval_table(before: dict | None, after: dict | None, sources: list) -> str:
    """Markdown table: per source R@3, FID, MM-dist, foot skate; the probe's overall pass rate."""
    head = ["model"] + [f"{s['name']} {c}" for s in sources for _, c in COLUMNS] + ["probe"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def row(label, ev, part):
        cells = [label]
        for s in sources:
            d = (ev or {}).get("datasets", {}).get(s["name"], {}).get(part)
            cells += [f"{d[k]:.3f}" if d else "-" for k, _ in COLUMNS]
        probe = (ev or {}).get("probe", {})
        cells.append(f"{probe['overall']:.3f}" if part == "generated" and "overall" in probe else "-")
        return "| " + " | ".join(cells) + " |"

    ref = after or before
    lines.append(row("real validation clips (ceiling)", ref, "real"))
    if before:
        lines.append(row(f"before: {pathlib.Path(before['model']).name}", before, "generated"))
    if after:
        lines.append(row(f"after: {pathlib.Path(after['model']).name}", after, "generated"))
    return "\n".join(lines)


# --- vocabulary ------------------------------------------------------------------------------------


def take_clauses(items: list) -> dict:
    """content -> the clauses of its training captions, for an imported library (one action per
    take, whatever its captions say): each clause of a caption is stored on its own, since the
    coverage check scores every clause of a prompt ("climbs, then jumps down": two)."""
    from training.coverage_score import split_clauses

    out: dict = {}
    for it in items:
        if it.get("split") == "train":
            for caption in it["captions"]:
                out.setdefault(it["content"], set()).update(c.strip().rstrip(".") for c in split_clauses(caption))
    return out


def take_phrase(items: list, content: str) -> str:
    """The shortest training caption of a take: what the coverage message names it by."""
    texts = [c for it in items if it["content"] == content and it.get("split") == "train" for c in it["captions"]]
    return min(texts, key=lambda t: (len(t), t)).rstrip(".")


# A new take's clause this close to one of the base's stored phrases (cosine of the coverage
# check's sentence embeddings) says what the base already does in other words: "a man dances" and
# "dance" 0.93, "a person punches" and "punch" 1.00, "a man fights with a sword" and "slash with a
# sword" 0.89, where the nearest base phrases of the new actions score 0.75 or less ("the person
# jumps forward" 0.74, "a person sits" 0.56). Such clauses are left to the base, so a prompt in
# those words keeps the base's action and guidance rather than the new take's (session 20: "A
# person dances happily." went to a CMU ballet take at 0.87 and ran at its guidance, 2.5).
PARAPHRASE = 0.85


def drop_paraphrases(clauses: dict, encoder, base_rows, base_actions: list) -> tuple[dict, dict]:
    """(clauses kept, {clause: base action} dropped) of content -> set of clause texts: a clause
    scoring PARAPHRASE or more against a base action's stored rows is the base's (see above)."""
    import numpy as np

    from training.coverage_score import sentence_embeddings

    texts = sorted({c for v in clauses.values() for c in v})
    if not texts:
        return clauses, {}
    owner = np.zeros(len(base_rows), int)
    for k, a in enumerate(base_actions):
        owner[a["rows"][0] : a["rows"][1]] = k
    sims = sentence_embeddings(encoder, texts) @ np.asarray(base_rows, np.float32).T
    dropped = {t: base_actions[owner[s.argmax()]]["content"] for t, s in zip(texts, sims) if s.max() >= PARAPHRASE}
    kept = {k: {c for c in v if c not in dropped} for k, v in clauses.items()}
    return {k: v for k, v in kept.items() if v}, dropped


def vocabulary(base: pathlib.Path, sources: list, per_action: int = 48):
    """(embeddings, metadata JSON, report) for the fine-tuned model: the base model's stored
    vocabulary (which describes the original data) plus the new sources' training clauses, one
    action per take, named by its shortest caption; the base's calibrated threshold is kept (its
    out-of-data sentences include actions the new data may now cover). A base without a
    vocabulary gets one from every source, calibrated (training.coverage).

    report["adapter_new"]: the added takes that a base with an action adapter routes to it,
    those whose clauses the base's other actions do not already cover (see covered_by)."""
    import numpy as np

    from training import coverage as cov
    from training.coverage_score import Vocabulary, sentence_embeddings
    from training.model.text_encoders import MiniLMEncoder

    tensors, meta = cov.read_model(base)
    has_base = cov.METADATA in meta and cov.TENSOR in tensors
    encoder = MiniLMEncoder()
    rows, actions, names = [], [], []
    if has_base:
        info = json.loads(meta[cov.METADATA])
        rows.append(tensors[cov.TENSOR].float().numpy().astype(np.float16))
        actions = list(info["actions"])
        names.append(info.get("dataset", base.name))
        threshold = info["threshold"]
    added = sources[1:] if has_base else sources
    refreshed: list = []
    if has_base:  # a library the base was already fine-tuned on has its takes rebuilt (today's rules)
        again = tuple(f"{s['name']}:" for s in added)
        refreshed = [a["content"] for a in actions if a["content"].startswith(again)]
        if refreshed:
            kept = [a for a in actions if a["content"] not in refreshed]
            slices = [rows[0][a["rows"][0] : a["rows"][1]] for a in kept]
            begin = np.cumsum([0] + [len(x) for x in slices])
            actions = [dict(a, rows=[int(begin[k]), int(begin[k + 1])]) for k, a in enumerate(kept)]
            rows[0] = np.concatenate(slices)
            log(f"  vocabulary: the base's {len(refreshed)} takes of {', '.join(sorted({s['name'] for s in added}))} "
                "are rebuilt from the data")  # fmt: skip
    base_count = len(actions)
    report_paraphrases: dict = {}  # clause -> the base action it restates (drop_paraphrases)
    left_whole: dict = {}  # take -> base action, for a take whose every clause restates the base's
    for s in added:
        index = json.loads((pathlib.Path(s["root"]) / "index.json").read_text())
        bandai = str(index.get("version", "")).startswith("bn-")
        items = []
        known = {a["content"] for a in actions}
        for it in index["items"]:  # imported takes: one action each, labelled by source and take
            items.append(it if bandai else dict(it, content=f"{s['name']}:{it['content']}", group=s["name"]))
        # A take still in the base's vocabulary (another library's) is not added twice; this library's
        # own were taken out above and are rebuilt. (Only training takes give an imported
        # library's actions their clauses.)
        items = [it for it in items if bandai or (it["content"] not in known and it["split"] == "train")]
        if not items:
            log(f"  vocabulary: {s['name']}: every take is already in the base's vocabulary")
            continue
        clauses = None if bandai else take_clauses(items)
        if clauses is not None and has_base:
            every, (clauses, dropped) = clauses, drop_paraphrases(clauses, encoder, rows[0], actions[:base_count])
            report_paraphrases.update(dropped)
            for content in sorted(set(every) - set(clauses)):  # all its clauses restate the base
                restated = [dropped[c] for c in every[content]]
                left_whole[content] = max(sorted(set(restated)), key=restated.count)
            if not clauses:
                continue
        emb, acts = cov.build_vocabulary({"items": items}, encoder, per_action, log=lambda *_: None, clauses=clauses)
        begin = sum(len(r) for r in rows)
        for a in acts:
            if not bandai:
                a["phrase"] = take_phrase(items, a["content"])
            a["rows"] = [a["rows"][0] + begin, a["rows"][1] + begin]
        rows.append(emb)
        actions += acts
        name = f"{s['name']} ({index.get('version')}, train split)"
        if name not in " + ".join(names):  # a refreshed library is named once
            names.append(name)
        log(f"  vocabulary: {s['name']}: {len(emb)} clauses of {len(acts)} actions added")
    embeddings = np.concatenate(rows).astype(np.float16)
    vocab = Vocabulary(embeddings.astype(np.float32), actions, 0.0)
    report = {"rows": len(embeddings), "actions": len(actions), "base_rows": len(rows[0]) if has_base else 0,
              "refreshed": refreshed,
              "left_to_base": report_paraphrases}  # fmt: skip
    config = json.loads(meta["config"])
    if has_base and config.get("adapter_from"):
        routed = set(config["adapter_actions"])
        own = [a for a in actions[:base_count] if a["content"] not in routed]
        report["adapter_new"], report["base_covers"] = [], {}
        for a in actions[base_count:]:
            covering = covered_by(embeddings[a["rows"][0] : a["rows"][1]], embeddings, own, threshold)
            if covering:
                report["base_covers"][a["content"]] = covering
            else:
                report["adapter_new"].append(a["content"])
        report["base_covers"].update(left_whole)
    if not has_base:
        cal = cov.calibrate(vocab, encoder)
        threshold = cal["threshold"]
        report["auroc"] = cal["auroc"]
    vocab.threshold = threshold
    from training.coverage_sentences import OUT_OF_DATA

    def embed(texts):
        return sentence_embeddings(encoder, texts)

    # Which of the calibration's out-of-data sentences the added data now covers (jumps, sitting ...)
    now_known = [(s, round(vocab.score(s, embed)["score"], 3)) for s, _ in OUT_OF_DATA]
    report["out_of_data_now_known"] = [(s, v) for s, v in now_known if v >= threshold]
    report["threshold"] = threshold
    meta_json = cov.vocabulary_metadata(actions, threshold, " + ".join(names), per_action)
    return embeddings, meta_json, report


def covered_by(clauses, embeddings, own: list, threshold: float) -> str | None:
    """The base action that already covers a new take (None: none does): the one nearest to most
    of the take's clauses, if at least half of them score the threshold against it. Such a take
    (a CMU walk, for the base's walks) stays out of the adapter, so the prompts it describes keep
    running the base exactly as before."""
    import numpy as np

    rows = np.concatenate([np.arange(*a["rows"]) for a in own])
    owner = np.concatenate([np.full(a["rows"][1] - a["rows"][0], k) for k, a in enumerate(own)])
    sims = clauses.astype(np.float32) @ embeddings[rows].astype(np.float32).T
    best = sims.argmax(1)
    near = owner[best]
    hits = sims[np.arange(len(best)), best] >= threshold
    k = int(np.bincount(near, minlength=len(own)).argmax())
    return own[k]["content"] if np.sum(hits & (near == k)) * 2 >= len(near) else None


# --- model file and card ---------------------------------------------------------------------------


def action_guidance(base_meta: dict, config, vocab_json: str, new_sources: set, guidance: float | None) -> dict:
    """metadata action_guidance of the fine-tuned file: the base's, plus `guidance` for every
    action the new sources brought that the model runs with its new weights (for a base with an
    adapter, the adapter's actions; the takes the base's own actions cover keep its guidance).

    Why: the bundled model's default guidance (1.25) was chosen for its language targets; a
    fine-tune's new actions, learnt from a few takes, come out far more often at 2.5 (the CMU
    set: jumps 25 % -> 67 % of takes, docs/training.md), while the base's prompts keep theirs."""
    in_vocab = vocabulary_actions(vocab_json)
    # the base's, for the actions still in the vocabulary (a refreshed take may have left it)
    out = {a: g for a, g in json.loads(base_meta.get("action_guidance") or "{}").items() if a in in_vocab}
    if guidance is None:
        return out
    if config.adapter_from:
        pool = config.adapter_actions
    else:
        pool = sorted(in_vocab)
    for a in pool:
        if a.split(":", 1)[0] in new_sources:
            out[a] = guidance
    return out


def vocabulary_actions(vocab_json: str) -> set:
    """The action names of a vocabulary's metadata JSON (known_actions)."""
    return {a["content"] for a in json.loads(vocab_json).get("actions", [])}


def routed_actions(base_routed, vocab_json: str, adapter_new) -> tuple:
    """The fine-tune's adapter actions: the base's that are still in the vocabulary (a take of a
    library added again is rebuilt, and may now be left to the base), then the new takes, once each."""
    in_vocab = vocabulary_actions(vocab_json)
    return tuple(dict.fromkeys([a for a in base_routed if a in in_vocab] + list(adapter_new)))


def write_model(ckpt_path: pathlib.Path, out: pathlib.Path, base: pathlib.Path, settings: dict, state: dict,
                vocab, adapter_new=(), new_guidance: float | None = None) -> dict:  # fmt: skip
    """Exports the checkpoint's EMA weights (fp16) with the model-card metadata; returns it.
    adapter_new: vocabulary actions to add to the adapter's (a base with an action adapter);
    new_guidance: the guidance of the new sources' actions (action_guidance)."""
    import torch

    from training.model.io import export_model
    from training.model.motionclr import MotionCLR, MotionCLRConfig

    ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    config = MotionCLRConfig.from_dict(ck["config"])
    if config.adapter_from:  # the new takes the base does not cover switch the adapter on
        config.adapter_actions = routed_actions(config.adapter_actions, vocab[1], adapter_new)
    model = MotionCLR(config)
    model.load_state_dict(ck["ema"])
    base_meta = _read_meta(base)
    sampled = ck.get("sampled") or {}
    total = sum(sampled.values()) or 1
    sources = [dict(s, sampled=sampled.get(s["name"], 0), sampled_share=round(sampled.get(s["name"], 0) / total, 4))
               for s in settings["sources"]]  # fmt: skip
    base_steps = int(base_meta["train_steps"]) if base_meta.get("train_steps") else None  # None: not recorded
    finetune = {
        "base": {"file": base.name, "model_name": base_meta.get("model_name"), "sha256": settings["base_sha256"],
                 "train_steps": base_steps, "license": base_meta.get("license")},
        **({"teacher": settings["teacher"]} if settings.get("teacher") else {}),
        "sources": [{k: s[k] for k in ("name", "role", "licence", "share", "train_motions", "sampled",
                                       "sampled_share", "version")} for s in sources],
        "steps": ck["step"], "steps_total": settings["train"]["steps"], "batch_size": settings["train"]["batch_size"],
        "lr": settings["train"]["lr"], "warmup": settings["train"]["warmup"], "seed": settings["train"]["seed"],
        "training_minutes": round(state.get("training_seconds", 0.0) / 60, 2),
        "training_cpu_minutes": round(state.get("training_cpu_seconds", 0.0) / 60, 2),
        "command": settings["command"],
    }  # fmt: skip
    if state.get("before") or state.get("after"):
        finetune["evaluation"] = {k: _eval_summary(state[k]) for k in ("before", "after") if state.get(k)}
    licence, attribution = licence_and_attribution(base_meta, sources)
    meta = {
        "license": licence,
        "attribution": attribution,
        "model_name": settings["name"],
        "train_steps": ck["step"],  # the fine-tune's own schedule (what --init-from continues); the base's: finetune
        "finetune": json.dumps(finetune, separators=(",", ":")),
    }
    for k in ("default_guidance", "default_sampler"):
        if k in base_meta:
            meta[k] = base_meta[k]
    new_sources = {s["name"] for s in sources if s["role"] == "new"}
    guided = action_guidance(base_meta, config, vocab[1], new_sources, new_guidance)
    if guided:
        meta["action_guidance"] = json.dumps(guided, separators=(",", ":"), sort_keys=True)
    export_model(model, out, ck["mean"], ck["std"], "f16", meta, vocab)
    return meta | {"finetune": finetune}


def _eval_summary(ev: dict) -> dict:
    out = {}
    for name, d in ev.get("datasets", {}).items():
        if "generated" in d:
            out[name] = {k: d["generated"][k] for k, _ in COLUMNS} | {"clips": d["generated"]["count"]}
    if "overall" in ev.get("probe", {}):
        out["probe"] = {"overall": ev["probe"]["overall"], "min_content": ev["probe"]["min_content"]}
    return out


def write_card(path: pathlib.Path, out: pathlib.Path, meta: dict, vocab_report: dict, table: str | None) -> None:
    ft = meta["finetune"]
    lines = [
        f"# Model card: {meta['model_name']} (fine-tuned)",
        "",
        f"`{out.name}`: fine-tuned from `{ft['base']['file']}` ({ft['base']['model_name']}, "
        + (f"{ft['base']['train_steps']} steps, " if ft["base"]["train_steps"] is not None else "")
        + f"sha256 {ft['base']['sha256'][:12]}) by `python -m training.finetune`"
        + (
            f"; the original data kept the answers of `{ft['teacher']['file']}` (sha256 "
            f"{ft['teacher']['sha256'][:12]}), the teacher."
            if ft.get("teacher")
            else "."
        ),
        "",
        "## Data",
        "",
        "| source | role | training motions | share of each batch | drawn in training | licence |",
        "|---|---|---|---|---|---|",
    ]
    for s in ft["sources"]:
        lines.append(f"| {s['name']} | {s['role']} | {s['train_motions']} | {s['share']:.3f} | "
                     f"{s['sampled']} ({s['sampled_share']:.3f}) | {s['licence']} |")  # fmt: skip
    lines += [
        "",
        "## Licence",
        "",
        meta["license"],
        "",
        f"Attribution: {meta['attribution']}",
        "",
        "## Training",
        "",
        f"{ft['steps']} of {ft['steps_total']} steps (batch {ft['batch_size']}, AdamW lr {ft['lr']} with "
        f"{ft['warmup']} warm-up steps and cosine decay, EMA weights, seed {ft['seed']}), "
        f"{ft['training_minutes']} min of wall time and {ft['training_cpu_minutes']} min of process CPU time "
        "for the training.",
        "",
        f"Command: `{ft['command']}`",
        "",
    ]
    guided = json.loads(meta.get("action_guidance") or "{}")
    if guided:
        values = sorted(set(guided.values()))
        lines += [f"Guidance: {len(guided)} actions of the added data run at "
                  + " / ".join(f"{v:g}" for v in values) + " (metadata action_guidance) when a request names "
                  f"none; every other prompt at the default {meta.get('default_guidance', '2.5')}.", ""]  # fmt: skip
    lines += [
        "## Vocabulary (coverage check)",
        "",
        f"{vocab_report['rows']} stored clauses over {vocab_report['actions']} actions "
        f"({vocab_report['base_rows']} from the base model, the rest from the new sources' training captions); "
        f"threshold {vocab_report['threshold']:.3f}"
        + (" (the base model's)." if vocab_report["base_rows"] else " (calibrated)."),
    ]
    left = vocab_report.get("left_to_base") or {}
    if left:
        lines += ["", f"Left to the base model ({len(left)} clauses of the new captions restate its actions, "
                  f"cosine {PARAPHRASE} or more, so those words keep the base's action and guidance): "
                  + "; ".join(f'"{c}" ({a})' for c, a in sorted(left.items())[:12])
                  + ("; ..." if len(left) > 12 else "") + "."]  # fmt: skip
    known = vocab_report.get("out_of_data_now_known") or []
    if known:
        lines += ["", "Calibration sentences outside the base data that the added data now covers: "
                  + "; ".join(f"\"{s}\" ({v:.2f})" for s, v in known) + "."]  # fmt: skip
    if table:
        lines += ["", "## Evaluation", "", "Evaluator (models/evaluator.safetensors) on each source's validation "
                  "split; probe: training.eval.probe (64 sentences x 3 seeds).", "", table]  # fmt: skip
    path.write_text("\n".join(lines) + "\n")


# --- the command -----------------------------------------------------------------------------------


def _guidance(text: str) -> float | None:
    if text == "model":
        return None
    try:
        g = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number or 'model'") from None
    if not 0.0 <= g <= 20.0:
        raise argparse.ArgumentTypeError(f"{g} is not in [0, 20]")
    return g


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", action="append", required=True, metavar="DATASET[:SHARE]",
                   help="a new dataset folder, optionally with its share of every batch (repeatable)")  # fmt: skip
    p.add_argument("--from", dest="base", type=pathlib.Path, default=DEFAULT_MODEL, help="the model to continue")
    p.add_argument("--out", type=pathlib.Path, required=True, help="the fine-tuned model file to write")
    p.add_argument("--cpu-minutes", type=float, default=None, help="process CPU time for this sitting's training")
    p.add_argument("--max-minutes", type=float, default=None, help="wall time for this sitting's training")
    p.add_argument("--original", type=pathlib.Path, default=None, help="the original data (default: Bandai cache)")
    p.add_argument("--original-share", type=float, default=0.5, help="share of every batch from the original data")
    p.add_argument(
        "--new-guidance",
        type=_guidance,
        default=2.5,
        help="guidance of prompts of the new data's actions (default 2.5; 'model': the base's default)",
    )
    p.add_argument("--new-balance", type=float, default=0.25,
                   help="a new dataset's draws per action ~ its windows ** this (1: every window alike)")  # fmt: skip
    p.add_argument("--steps", type=int, default=1500, help="the fine-tune's schedule length")
    p.add_argument("--batch-size", type=int, default=None, help="default: --config's")
    p.add_argument("--lr", type=float, default=None, help="default 1e-4; 4e-4 for a base with an adapter")
    p.add_argument("--warmup", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ema-decay", type=float, default=None, help="the exported average's decay (default: --config's)")
    p.add_argument("--config", type=pathlib.Path, default=None,
                   help="the train section to start from (default: training/configs/default.json; for a base "
                   "with an adapter, the adapter's recipe)")  # fmt: skip
    p.add_argument("--teacher-loss", type=float, default=2.0,
                   help="a base with an adapter: weight of the teacher's answers on the original data")  # fmt: skip
    p.add_argument("--teacher", type=pathlib.Path, default=None,
                   help="a base with an adapter: the model whose answers the original data keeps (default: the "
                   "first weights of the base's lineage, the bundled model for a fine-tune of it)")  # fmt: skip
    p.add_argument("--name", default=None, help="model_name (default: the output's file name)")
    p.add_argument("--run-dir", type=pathlib.Path, default=None, help="default: runs/finetune/<output name>")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--no-eval", action="store_true", help="skip the evaluation before and after")
    p.add_argument("--eval-clips", type=int, default=128, help="validation clips per source for the evaluator")
    p.add_argument("--licence", action="append", default=[], metavar="NAME=TEXT", help="a source's licence")
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = make_parser().parse_args(argv)
    t_start = time.time()
    args.base = args.base.resolve()
    args.out = args.out.resolve()
    if not args.base.is_file():
        raise SystemExit(f"{args.base}: no such model file")
    args.name = args.name or args.out.stem
    args.config = args.config or default_config(args.base)
    if args.lr is None:
        args.lr = 4e-4 if has_adapter(args.base) else 1e-4
    if args.teacher is not None:
        args.teacher = args.teacher.resolve()
        if not args.teacher.is_file():
            raise SystemExit(f"--teacher {args.teacher}: no such model file")
        _read_meta(args.teacher)  # a MotionCLR file, or a clear error
        if not has_adapter(args.base):
            raise SystemExit("--teacher applies to a base with an action adapter (a base without one trains all "
                             "its weights, with no teacher)")  # fmt: skip
    elif has_adapter(args.base):
        args.teacher = first_weights(args.base)
    run_dir = (args.run_dir or REPO / "runs" / "finetune" / args.out.stem).resolve()
    sources = plan_sources(args)
    cfg = make_config(args.base, sources, args)
    train = cfg.to_dict()["train"]
    settings = {
        "base": str(args.base), "base_sha256": _sha256(args.base), "name": args.name,
        "teacher": {"file": args.teacher.name, "sha256": _sha256(args.teacher)} if args.teacher else None,
        "sources": [{k: s[k] for k in ("name", "root", "role", "share", "licence", "train_motions", "version",
                                       "balance")}
                    for s in sources],
        "train": train,
        "command": "python -m training.finetune " + " ".join(argv),
    }  # fmt: skip
    run_dir.mkdir(parents=True, exist_ok=True)
    settings_path, state_path = run_dir / SETTINGS, run_dir / STATE
    if settings_path.exists():
        old = json.loads(settings_path.read_text())
        same = {k: old.get(k) for k in ("base_sha256", "sources", "train")}
        if same != {k: settings[k] for k in same}:
            raise SystemExit(f"{run_dir} holds another fine-tune (other base, data, shares or schedule): "
                             "rerun its own command, or give another --run-dir")  # fmt: skip
        settings["command"] = old["command"]
    else:
        settings_path.write_text(json.dumps(settings, indent=1))
    state = json.loads(state_path.read_text()) if state_path.exists() else {}

    def save_state():
        state_path.write_text(json.dumps(state, indent=1))

    log(f"fine-tune of {args.base.name} -> {args.out} (run folder {run_dir})")
    for s in sources:
        log(f"  {s['role']:8s} {s['name']}: {s['train_motions']} training motions, share {s['share']:.3f}, "
            f"licence: {s['licence']}")  # fmt: skip
    evaluating = not args.no_eval
    if evaluating and "before" not in state:
        log("[1/4] evaluating the base model")
        state["before"] = evaluate(args.base, sources, args)
        save_state()
        log(f"  done in {state['before']['seconds'] / 60:.1f} min")
    budget = [f"{args.cpu_minutes:g} CPU min" if args.cpu_minutes else "",
              f"{args.max_minutes:g} wall min" if args.max_minutes else ""]  # fmt: skip
    msg = "[2/4] training (" + (" or ".join(b for b in budget if b) or "no time limit") + " this sitting"
    if evaluating and "before" in state:
        msg += (
            f"; the evaluation after, when the schedule is done, takes about {state['before']['seconds'] / 60:.1f} min"
        )
    log(msg + "; the bar's ETA is the whole schedule's)")
    licence, attribution = licence_and_attribution(_read_meta(args.base), sources)

    from training.trainer import RunOptions
    from training.trainer import train as run_training

    t_train, cpu_train = time.time(), time.process_time()
    result = run_training(cfg, RunOptions(run_dir=run_dir, max_cpu_minutes=args.cpu_minutes,
                                          max_minutes=args.max_minutes, threads=args.threads, init_from=args.base,
                                          restart_schedule=True, model_name=args.name,
                                          metadata={"license": licence, "attribution": attribution}))  # fmt: skip
    state["training_seconds"] = state.get("training_seconds", 0.0) + (time.time() - t_train)
    state["training_cpu_seconds"] = state.get("training_cpu_seconds", 0.0) + (time.process_time() - cpu_train)
    state["sampled"] = result["sampled"]
    save_state()
    finished = result["step"] >= result["steps_total"]
    total = sum(result["sampled"].values()) or 1
    log(f"  step {result['step']} of {result['steps_total']}; drawn per source: "
        + ", ".join(f"{k} {v} ({v / total:.3f})" for k, v in result["sampled"].items()))  # fmt: skip

    log("[3/4] vocabulary and export")
    embeddings, vocab_json, vocab_report = vocabulary(args.base, sources)
    if vocab_report["out_of_data_now_known"]:
        log("  out-of-data calibration sentences the added data now covers: "
            + "; ".join(f"{s} ({v:.2f})" for s, v in vocab_report["out_of_data_now_known"]))  # fmt: skip
    if vocab_report.get("left_to_base"):
        log(
            f"  vocabulary: {len(vocab_report['left_to_base'])} clauses of the new captions restate the base's own "
            "actions and are left to it (" + ", ".join(sorted(set(vocab_report["left_to_base"].values()))) + ")"
        )
    if "adapter_new" in vocab_report:
        covers = vocab_report["base_covers"]
        log(f"  action adapter: {len(vocab_report['adapter_new'])} new takes switch it on; {len(covers)} the base's "
            "own actions cover stay off it" + (" (" + ", ".join(f"{a}: {b}" for a, b in sorted(covers.items())) + ")"
                                              if covers else ""))  # fmt: skip
    new = vocab_report.get("adapter_new", ())  # the takes that join the adapter's actions
    if evaluating and finished and "after" not in state:
        meta = write_model(
            run_dir / "ckpt.pt", args.out, args.base, settings, state, (embeddings, vocab_json), new, args.new_guidance
        )
        log("[4/4] evaluating the fine-tuned model")
        state["after"] = evaluate(args.out, sources, args)
        save_state()
    meta = write_model(
        run_dir / "ckpt.pt", args.out, args.base, settings, state, (embeddings, vocab_json), new, args.new_guidance
    )
    table = eval_table(state.get("before"), state.get("after"), sources) if evaluating else None
    card = args.out.with_suffix(".md")
    write_card(card, args.out, meta, vocab_report, table)
    log(f"wrote {args.out} and its model card {card}")
    if table:
        log(table)
    if not finished:
        log(f"stopped on the time budget at step {result['step']} of {result['steps_total']}: rerun the same "
            "command to continue (the evaluation after runs when the schedule is done)")  # fmt: skip
    log(f"total {(time.time() - t_start) / 60:.1f} min")
    print(json.dumps({"out": str(args.out), "step": result["step"], "steps_total": result["steps_total"],
                      "finished": finished, "sampled": result["sampled"], "license": meta["license"]}))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
