"""A compact file that rebuilds the training data where the motion capture is not (a GPU machine
that receives only a working tree of under 64 MiB).

The shared archive is 78 MB of BVH and the built cache about 1 GB of features, neither of which
travels. Everything the dataset build (training/data/build_dataset.py) derives comes from each
clip's 20 fps SMPL-22 joints and its labels, so the pack holds only those, plus the frozen text
encoder that the build counts caption lengths with and the trainer encodes captions with:

- `joints`: every clip's joints after the build's own BVH reading and resampling, rounded to
  0.1 mm, each joint relative to its parent (the root absolute), then as second differences
  along time within each clip (the first frame apart in `first`, int32; the second a first
  difference), int16, one row per coordinate: positions change smoothly, so the numbers are
  small and zlib stores them in under a byte. Rounding to a millimetre would save a third of the
  joints' share, but the features are differences of positions (the root's yaw rate most of
  all, from the hips and shoulders) and moved by up to 19 standard deviations; at 0.1 mm the
  rebuilt set has the same motions and captions and its features stay within a fraction of a
  standard deviation of a BVH build (tests/python/test_gpu_run.py measures both).
- `clips`: JSON, one entry per clip in the build's order: take, content, style, frames.
- `minilm.*`: all-MiniLM-L6-v2. The layers' matrices are int8 with a float32 scale per output row
  (float16 would be 20 MiB, too much beside the joints and the tree); embeddings, biases and
  norms are float16, and the word-piece table keeps only the rows the caption vocabulary can use
  (`caption_token_ids`): the other 29,000 rows are zero and cost nothing once compressed.
  `minilm.files` holds its config and vocabulary files. The unpack step checks that every
  caption of the rebuilt set uses kept rows only; the encoder's features differ from the full
  model's by the int8 rounding (cosine at least 0.998 per token, tests/python/test_gpu_run.py).

`unpack_encoder` writes the encoder folder (pointed at by MOTIONCLR_MINILM_DIR) and returns the pack
path, which `build_dataset.build` takes as its source.
"""

from __future__ import annotations

import ast
import json
import pathlib
import string
import sys

import numpy as np

from training.data.skeleton import PARENTS

PACK_VERSION = 2  # 2: joints relative to their parents
UNIT = 1e-4  # metres per stored unit (0.1 mm)
# vocab.txt is the whole word-piece tokenizer (BertTokenizer reads no tokenizer.json).
ENCODER_FILES = ("config.json", "vocab.txt", "tokenizer_config.json", "special_tokens_map.json")

EMBEDDINGS = "embeddings.word_embeddings.weight"


def caption_words() -> set[str]:
    """Every word the caption generator can write: the string literals of the caption modules
    (phrases, subjects, adverbs, number words), split on spaces and braces, plus numbers."""
    from training.data import captions, describe

    words = {str(n) for n in range(1000)} | set(string.punctuation)
    for module in (captions, describe):
        tree = ast.parse(pathlib.Path(module.__file__).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                text = node.value
                for ch in "{}()[],.;:!?\"'":
                    text = text.replace(ch, " ")
                words.update(w for w in text.split() if w)
    return words


def caption_token_ids(tokenizer) -> set[int]:
    """Word-piece ids the captions can use: their words alone and in context (a word-piece
    tokenizer splits each word on its own, so per-word ids are the whole set), plus specials."""
    ids = set(tokenizer.all_special_ids)
    for word in caption_words():
        ids.update(tokenizer(word, add_special_tokens=False)["input_ids"])
    return ids


def read_joints(clips: list) -> list:
    from tqdm import tqdm

    from training.data.build_dataset import SOURCE_FPS, TARGET_FPS, bandai_to_smpl, resample
    from training.data.bvh import parse_bvh

    return [
        resample(bandai_to_smpl(parse_bvh(c["path"])), SOURCE_FPS, TARGET_FPS)
        for c in tqdm(clips, desc="clips", unit="clip", file=sys.stdout)
    ]


def pack(source: pathlib.Path, out: pathlib.Path, work: pathlib.Path, encoder_dir: pathlib.Path | None = None) -> dict:
    """Writes the pack for the clips under `source` (the shared tarball or an extracted folder;
    a tarball is extracted into `work`). Returns a summary with the sizes."""
    from training.data.build_dataset import list_clips, locate_datasets

    clips = list_clips(locate_datasets(source, work))
    return write_pack(out, clips, read_joints(clips), encoder_dir)


def write_pack(out: pathlib.Path, clips: list, joints: list, encoder_dir: pathlib.Path | None = None) -> dict:
    """clips: the build's clip entries (take, content, style); joints: theirs, [T, 22, 3] metres."""
    from safetensors.torch import load_file

    from training.model.text_encoders import load_reference_tokenizer, minilm_model_dir

    lengths = np.array([len(j) for j in joints], np.int64)
    coded, first = [], []
    for j in joints:
        # Each joint relative to its parent (the root stays absolute), exactly, in integers: a
        # hand then moves by its forearm's turn alone, not the whole body's path, so its
        # differences are smaller (the joints take 12 % fewer bytes).
        v = np.round(j / UNIT).astype(np.int64)
        v[:, 1:] -= v[:, PARENTS[1:]]
        v = v.reshape(len(j), -1)
        d = np.zeros_like(v)  # row 0 stays 0: the first frame is stored apart, as int32
        d[1:] = v[1:] - v[:-1]  # first differences: velocity
        d[2:] -= (v[1:-1] - v[:-2]).copy()  # second differences from the third frame: acceleration
        coded.append(d)
        first.append(v[0])
    coded = np.concatenate(coded)
    if np.abs(coded).max() > 32767:
        raise ValueError("a joint moves too fast between frames for the int16 differences")
    entries = [
        {"take": c["take"], "content": c["content"], "style": c["style"], "frames": int(n)}
        for c, n in zip(clips, lengths)
    ]

    encoder_dir = pathlib.Path(encoder_dir or minilm_model_dir())
    tokenizer = load_reference_tokenizer(encoder_dir)
    keep = sorted(caption_token_ids(tokenizer))
    state = load_file(str(encoder_dir / "model.safetensors"))
    arrays = {}
    for name, tensor in state.items():
        value = tensor.float().numpy()
        if name.endswith(EMBEDDINGS):
            reduced = np.zeros_like(value)
            reduced[keep] = value[keep]
            value = reduced
        if value.ndim == 2 and "embeddings" not in name:
            # Per output row: the rows of one matrix differ in scale by several times.
            scale = np.maximum(np.abs(value).max(axis=1, keepdims=True), 1e-12) / 127.0
            arrays[f"minilm.{name}"] = np.round(value / scale).astype(np.int8)
            arrays[f"minilm.{name}.scale"] = scale.astype(np.float32)
        else:
            arrays[f"minilm.{name}"] = value.astype(np.float16)
    files = {name: (encoder_dir / name).read_text() for name in ENCODER_FILES if (encoder_dir / name).is_file()}

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        joints=np.ascontiguousarray(coded.astype(np.int16).T),  # coordinate-major: smoother for zlib
        first=np.array(first, np.int32),
        lengths=lengths,
        clips=np.frombuffer(json.dumps(entries).encode(), np.uint8),
        kept_token_ids=np.array(keep, np.int32),
        meta=np.frombuffer(json.dumps({"version": PACK_VERSION, "unit_m": UNIT}).encode(), np.uint8),
        **{"minilm.files": np.frombuffer(json.dumps(files).encode(), np.uint8)},
        **arrays,
    )
    tmp.replace(out)  # never half a pack under the real name
    return {"clips": len(clips), "frames": int(lengths.sum()), "kept_tokens": len(keep), "bytes": out.stat().st_size}


def _json(z, key: str):
    return json.loads(bytes(z[key]).decode())


def is_pack(path: pathlib.Path) -> bool:
    return pathlib.Path(path).is_file() and str(path).endswith(".npz")


def read_clips(path: pathlib.Path) -> list:
    """The pack's clips as the build lists them, each with its joints [T, 22, 3] in metres."""
    with np.load(path) as z:
        meta = _json(z, "meta")
        if meta.get("version") != PACK_VERSION:
            raise ValueError(f"{path}: pack version {meta.get('version')}, this code reads {PACK_VERSION}")
        coded = z["joints"].T.astype(np.int64)
        first = z["first"].astype(np.int64)
        lengths = z["lengths"]
        entries = _json(z, "clips")
    out, start = [], 0
    for k, (entry, n) in enumerate(zip(entries, lengths)):
        d = coded[start : start + n].copy()
        d[0] = first[k]
        start += n
        d[1:] = np.cumsum(d[1:], axis=0)  # accelerations -> velocities (the second row is one)
        v = np.cumsum(d, axis=0).reshape(n, 22, 3)  # velocities -> positions
        for child, parent in enumerate(PARENTS[1:], start=1):  # parents come before their children
            v[:, child] += v[:, parent]
        joints = v.astype(np.float64) * meta["unit_m"]
        out.append({"take": entry["take"], "content": entry["content"], "style": entry["style"], "joints": joints})
    return out


def unpack_encoder(path: pathlib.Path, folder: pathlib.Path) -> pathlib.Path:
    """Writes the pack's MiniLM as a transformers model folder (float16 weights) and returns it."""
    import torch
    from safetensors.torch import save_file

    folder.mkdir(parents=True, exist_ok=True)
    with np.load(path) as z:
        for name, text in _json(z, "minilm.files").items():
            (folder / name).write_text(text)
        names = [k for k in z.files if k.startswith("minilm.") and k != "minilm.files" and not k.endswith(".scale")]
        tensors = {}
        for key in names:
            value = z[key].astype(np.float32)
            if key + ".scale" in z.files:
                value = value * z[key + ".scale"]
            tensors[key[len("minilm.") :]] = torch.from_numpy(value)
    save_file(tensors, str(folder / "model.safetensors"), metadata={"format": "pt"})
    return folder


def kept_token_ids(path: pathlib.Path) -> set[int]:
    with np.load(path) as z:
        return set(z["kept_token_ids"].tolist())


def check_captions(captions: list, tokenizer, kept: set[int]) -> None:
    """Fails when a caption uses a word piece whose embedding the pack left out (its features
    would be wrong): the caption vocabulary grew past what caption_words() finds."""
    missing = {}
    for text in captions:
        for i in tokenizer(text, add_special_tokens=False)["input_ids"]:
            if i not in kept:
                missing.setdefault(tokenizer.convert_ids_to_tokens(i), text)
    if missing:
        sample = ", ".join(f"{t!r} (in {c!r})" for t, c in list(missing.items())[:5])
        raise ValueError(f"{len(missing)} word pieces of the captions are not in the pack: {sample}; repack")
