"""Motion-text datasets for the trainer: our Bandai-Namco build and the HumanML3D layout.

Both yield (caption, normalised features [L, 263], L) with random captions and random crops, and
both expose `captions()` (every caption the split can produce) so the trainer can precompute the
frozen text encoder's features once.
"""

from __future__ import annotations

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
        # Sampling groups (content for single motions; "composition", "stop"), after the length filter.
        kept = [it for it in self.items if it["length"] >= 40]
        self.groups = [it.get("group", it["content"]) for it in kept]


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
