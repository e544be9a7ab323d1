"""Motion-text datasets for the trainer: our Bandai-Namco build (and libraries imported in the same
format by training.import_mocap), the HumanML3D layout, and mixtures of built datasets at stated
shares (MixtureDataset, data.kind "mixture": fine-tuning).

All yield (caption, normalised features [L, 263], L) with random captions and random crops, and
both expose `captions()` (every caption the split can produce) so the trainer can precompute the
frozen text encoder's features once.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import random

import numpy as np


class MotionTextDataset:
    """Common sampling logic over a list of (features, captions) motions."""

    def __init__(self, motions: list, mean: np.ndarray, std: np.ndarray, max_frames: int, min_frames: int = 40):
        self.motions = [m for m in motions if len(m[0]) >= min_frames]
        if not self.motions:
            raise ValueError("dataset is empty after the length filter")
        self.mean = mean.astype(np.float32)
        self.std = std.astype(np.float32)
        self.max_frames = max_frames

    def __len__(self) -> int:
        return len(self.motions)

    def captions(self) -> list:
        return sorted({c for _, caps in self.motions for c in caps})

    def sampling_weights(self, balance: dict | None) -> list | None:
        """Per-motion sampling probabilities that balance the groups (None: uniform over motions).

        With hundreds of walks and raised hands beside a few windows of one kick take, uniform
        sampling shows the model a kick once in hundreds of steps. `balance` gives each group a
        share proportional to (its size ** power), so rare groups are seen far more often than
        their count and large ones a little less; groups listed in `fixed` get that fixed share
        of the batch instead (compositions, stops). Every motion of a group is equally likely.
        """
        groups = getattr(self, "groups", None)
        if not balance or groups is None:
            return None
        power = float(balance.get("power", 0.25))
        fixed = {k: float(v) for k, v in balance.get("fixed", {}).items()}
        unknown = set(balance) - {"power", "fixed"}
        if unknown:
            raise ValueError(f"unknown data.balance keys {sorted(unknown)}: expected 'power' and 'fixed'")
        sizes = {}
        for g in groups:
            sizes[g] = sizes.get(g, 0) + 1
        free = 1.0 - sum(share for g, share in fixed.items() if g in sizes)
        if free <= 0:
            raise ValueError("data.balance.fixed shares leave nothing for the other groups")
        raw = {g: n**power for g, n in sizes.items() if g not in fixed}
        total = sum(raw.values())
        share = {g: free * r / total for g, r in raw.items()} | {g: fixed[g] for g in sizes if g in fixed}
        self.group_shares = share
        return [share[g] / sizes[g] for g in groups]

    def sample(self, index: int, rng: random.Random) -> tuple:
        feats, caps = self.motions[index]
        # Frame 0 of a HumanML3D-format clip is an outlier: its root rotation is forced to the
        # identity, so its yaw rate holds the whole offset to the smoothed heading of frame 1
        # (about 20x a typical frame's; in normalised units tens of standard deviations). A model
        # trained on it learns a random turn on its first frame, which shows as a pop at the
        # start of every take. Frame 1 onward is self-consistent, so crops start there.
        feats = feats[1:]
        length = min(len(feats), self.max_frames)
        start = rng.randint(0, len(feats) - length)
        x = (np.asarray(feats[start : start + length], np.float32) - self.mean) / self.std
        return rng.choice(caps), x, length


def item_groups(items: list) -> list:
    """The sampling group of each item that passes the length filter (content for single motions;
    "composition", "stop"; an imported library's name)."""
    return [it.get("group", it["content"]) for it in items if it["length"] >= 40]


class BandaiDataset(MotionTextDataset):
    """The cache written by training.data.build_dataset."""

    def __init__(self, root: pathlib.Path, split: str, max_frames: int = 196, with_compositions: bool = True):
        root = pathlib.Path(root)
        index = json.loads((root / "index.json").read_text())["items"]
        features = np.load(root / "features.npy", mmap_mode="r")
        motions = []
        self.items = []
        for it in index:
            if it["split"] != split or (not with_compositions and it["id"].startswith("comp")):
                continue
            motions.append((features[it["start"] : it["start"] + it["length"]], it["captions"]))
            self.items.append(it)
        super().__init__(motions, np.load(root / "mean.npy"), np.load(root / "std.npy"), max_frames)
        self.groups = item_groups(self.items)


class HumanML3DDataset(MotionTextDataset):
    """The HumanML3D layout: new_joint_vecs/*.npy, texts/*.txt ("caption#tokens#start#end"), <split>.txt.

    Timed captions (start/end in seconds, not 0) become their own sub-clips, as HumanML3D does.
    Normalisation comes from Mean.npy / Std.npy in the folder, with feat_bias applied on top.
    """

    def __init__(self, root: pathlib.Path, split: str, max_frames: int = 196, feat_bias: float = 5.0, fps: int = 20):
        root = pathlib.Path(root)
        names = (root / f"{split}.txt").read_text().split()
        motions = []
        for name in names:
            vec = root / "new_joint_vecs" / f"{name}.npy"
            txt = root / "texts" / f"{name}.txt"
            if not vec.exists() or not txt.exists():
                continue
            feats = np.load(vec)
            whole = []
            for line in txt.read_text().splitlines():
                parts = line.strip().split("#")
                if not parts[0]:
                    continue
                begin = float(parts[2]) if len(parts) > 3 and parts[2] else 0.0
                end = float(parts[3]) if len(parts) > 3 and parts[3] else 0.0
                if begin == 0.0 and end == 0.0:
                    whole.append(parts[0])
                else:
                    sub = feats[int(begin * fps) : int(end * fps)]
                    if 40 <= len(sub) < 200:
                        motions.append((sub, [parts[0]]))
            if whole and 40 <= len(feats) < 200:
                motions.append((feats, whole))
        mean = np.load(root / "Mean.npy")
        std = np.load(root / "Std.npy").copy()
        std[0:4] /= feat_bias
        std[259:263] /= feat_bias
        super().__init__(motions, mean, std, max_frames)


class MixtureDataset:
    """Several datasets drawn at stated shares of every batch (fine-tuning: the new data beside the
    original, so the old actions are not forgotten). The one place sources are mixed; the trainer
    sees an ordinary dataset whose sampling weights carry the shares.

    `sources` is a list of (name, dataset, share, balance): source s gets `share` of the draws
    whatever its size, and within it a motion is drawn uniformly or by that source's own group
    balance (MotionTextDataset.sampling_weights). Every source is normalised with one mean/std
    (`mean`, `std`: a fine-tune keeps its model's), since the model has a single normalisation.
    """

    def __init__(self, sources: list, mean: np.ndarray, std: np.ndarray):
        if not sources:
            raise ValueError("a mixture needs at least one source")
        total = sum(share for _, _, share, _ in sources)
        if abs(total - 1.0) > 1e-6 or any(share <= 0 for _, _, share, _ in sources):
            raise ValueError(f"mixture shares must be positive and sum to 1, got {[s for _, _, s, _ in sources]}")
        self.names = [name for name, _, _, _ in sources]
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"mixture sources need distinct names, got {self.names}")
        self.datasets = [ds for _, ds, _, _ in sources]
        self.shares = {name: float(share) for name, _, share, _ in sources}
        self.balances = [balance for _, _, _, balance in sources]
        self.mean = np.asarray(mean, np.float32)
        self.std = np.asarray(std, np.float32)
        for ds in self.datasets:
            ds.mean, ds.std = self.mean, self.std  # their sample() normalises with these
        self.offsets = [0]
        for ds in self.datasets:
            self.offsets.append(self.offsets[-1] + len(ds))
        self.max_frames = min(ds.max_frames for ds in self.datasets)
        # Sampling groups of every motion (an imported library's are its name), so a teacher can
        # keep the original source's groups (training.finetune of a model with an adapter).
        if all(getattr(ds, "groups", None) for ds in self.datasets):
            self.groups = [g for ds in self.datasets for g in ds.groups]

    def __len__(self) -> int:
        return self.offsets[-1]

    def locate(self, index: int) -> tuple[int, int]:
        """(source number, index within that source) of a mixture index."""
        import bisect

        k = bisect.bisect_right(self.offsets, index) - 1
        return k, index - self.offsets[k]

    def source_of(self, index: int) -> str:
        return self.names[self.locate(index)[0]]

    def captions(self) -> list:
        return sorted({c for ds in self.datasets for c in ds.captions()})

    def sampling_weights(self, balance: dict | None = None) -> list:
        """Per-motion probabilities: share of the source x the motion's probability within it."""
        if balance:
            raise ValueError("data.balance is per source in a mixture (data.sources[i].balance)")
        weights = []
        for ds, balance_s, name in zip(self.datasets, self.balances, self.names):
            inner = ds.sampling_weights(balance_s) or [1.0 / len(ds)] * len(ds)
            scale = self.shares[name] / sum(inner)
            weights.extend(w * scale for w in inner)
        self.group_shares = dict(self.shares)  # what the trainer prints as the sampling shares
        return weights

    def sample(self, index: int, rng: random.Random) -> tuple:
        k, i = self.locate(index)
        return self.datasets[k].sample(i, rng)


BANDAI_LICENCE = "CC BY-NC 4.0 (Bandai-Namco-Research-Motiondataset, Bandai Namco Research Inc.)"


def dataset_info(root: pathlib.Path) -> dict:
    """What a built dataset's index says about itself: name, licence, version, train motions.

    Imported libraries (training.import_mocap) carry a name and licence; a Bandai-Namco build
    (version bn-*) carries neither, and its licence is the Bandai-Namco dataset's."""
    root = pathlib.Path(root)
    index = json.loads((root / "index.json").read_text())
    version = str(index.get("version", ""))
    bandai = version.startswith("bn-")
    licence = index.get("licence") or (BANDAI_LICENCE if bandai else None)
    name = index.get("name") or ("bandai-namco" if bandai else root.name)
    train = sum(1 for it in index["items"] if it["split"] == "train" and it["length"] >= 40)
    return {"name": name, "licence": licence, "version": version, "train_motions": train, "root": str(root)}


def resolve_sources(data_cfg) -> list:
    """data.sources of a mixture config -> [{name, root, share, licence, balance, ...}], building the
    Bandai cache for a source without a root."""
    out = []
    for s in data_cfg.sources:
        root = s.root
        if not root:
            from training.data.build_dataset import build, default_source

            root = build(default_source(), pathlib.Path(data_cfg.cache))
        info = dataset_info(pathlib.Path(root))
        info["name"] = s.name or info["name"]
        info["licence"] = s.licence or info["licence"]
        info["share"] = s.share
        info["balance"] = dataclasses.asdict(s.balance) if s.balance is not None else None
        out.append(info)
    return out


def load_stats(path: pathlib.Path) -> tuple[np.ndarray, np.ndarray]:
    """mean, std of a model file (.safetensors: meta.mean, meta.std) or of a dataset folder."""
    path = pathlib.Path(path)
    if path.suffix == ".safetensors":
        from safetensors import safe_open

        with safe_open(str(path), framework="np") as f:
            return f.get_tensor("meta.mean").astype(np.float32), f.get_tensor("meta.std").astype(np.float32)
    return np.load(path / "mean.npy").astype(np.float32), np.load(path / "std.npy").astype(np.float32)


def mixture_from_config(data_cfg, split: str, max_frames: int) -> MixtureDataset:
    sources = resolve_sources(data_cfg)
    datasets = [BandaiDataset(pathlib.Path(s["root"]), split, max_frames) for s in sources]
    mean, std = load_stats(pathlib.Path(data_cfg.stats or sources[0]["root"]))
    mix = MixtureDataset([(s["name"], ds, s["share"], s["balance"]) for s, ds in zip(sources, datasets)], mean, std)
    mix.sources = sources
    return mix
