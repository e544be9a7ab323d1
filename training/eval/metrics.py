"""Evaluation metrics on evaluator embeddings and on joint positions (NumPy only).

Embedding metrics follow Guo et al. (2022): distances are Euclidean in the evaluator's embedding
space. Our evaluator outputs unit vectors, so every distance lies in [0, 2]; values are therefore
not comparable in scale with numbers reported on HumanML3D (512-d, unnormalised).

Physical metrics work on joints [T, 22, 3] in metres, Y up, floor at y = 0, 20 fps.
"""

from __future__ import annotations

import numpy as np
from scipy import linalg

FOOT_JOINTS = (10, 11)  # left_foot, right_foot (the toe end of the SMPL foot)
SKATE_HEIGHT = 0.05  # metres: below this a foot counts as touching the floor
SKATE_SPEED = 0.025  # metres per frame (at 20 fps, 0.5 m/s) of horizontal foot motion


# -- embedding metrics ------------------------------------------------------------------------------
def distance_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances [len(a), len(b)]."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    sq = (a**2).sum(1)[:, None] + (b**2).sum(1)[None] - 2.0 * a @ b.T
    return np.sqrt(np.maximum(sq, 0.0))


def r_precision(
    text: np.ndarray, motion: np.ndarray, batch: int = 32, top_k: int = 3, repeats: int = 10, seed: int = 0
) -> np.ndarray:
    """Top-1..top_k accuracy of ranking each motion's own caption among the `batch` captions of its batch.

    Rows i of `text` and `motion` are a matching pair. The pairs are shuffled into batches of
    `batch` distinct motions (the remainder is dropped, as Guo et al. do; a set smaller than one
    batch becomes a single smaller batch, which raises chance level). Within a batch every motion
    ranks all captions by distance; a stable argsort after the random shuffle breaks exact ties
    (identical caption strings) at random. The result is averaged over `repeats` shuffles, which
    costs nothing (the embeddings are fixed) and removes most of the batching noise.
    """
    n = len(text)
    if n != len(motion) or n < 2:
        raise ValueError(f"need at least 2 matching pairs, got {len(text)} texts and {len(motion)} motions")
    size = min(batch, n)
    rng = np.random.default_rng(seed)
    hits = np.zeros(top_k)
    count = 0
    for _ in range(repeats):
        order = rng.permutation(n)
        for s in range(0, n - size + 1, size):
            idx = order[s : s + size]
            d = distance_matrix(motion[idx], text[idx])
            ranks = np.argsort(d, axis=1, kind="stable")
            true_rank = np.argmax(ranks == np.arange(size)[:, None], axis=1)
            hits += (true_rank[:, None] < np.arange(1, top_k + 1)[None]).sum(0)
            count += size
    return hits / count


def chance_r_precision(batch: int = 32, top_k: int = 3) -> np.ndarray:
    return np.arange(1, top_k + 1) / batch


def matching_distance(text: np.ndarray, motion: np.ndarray) -> float:
    """MM-distance: mean distance between each motion and its own caption."""
    return float(np.linalg.norm(np.asarray(text, np.float64) - np.asarray(motion, np.float64), axis=1).mean())


def gaussian_stats(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, np.float64)
    return x.mean(0), np.cov(x, rowvar=False)


def frechet_distance(mu1, sigma1, mu2, sigma2, eps: float = 1e-6) -> float:
    """||mu1 - mu2||^2 + Tr(S1 + S2 - 2 (S1 S2)^(1/2)) between two Gaussians."""
    diff = mu1 - mu2
    covmean = linalg.sqrtm(sigma1 @ sigma2)
    if not np.isfinite(covmean).all():
        # Singular products (fewer samples than dimensions) need a nudge to have a square root.
        offset = np.eye(len(sigma1)) * eps
        covmean = linalg.sqrtm((sigma1 + offset) @ (sigma2 + offset))
    # sqrtm of a product of PSD matrices is real up to rounding; drop the imaginary residue.
    covmean = np.real(covmean)
    return float(diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2.0 * np.trace(covmean))


def fid(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between Gaussian fits of two embedding sets."""
    return frechet_distance(*gaussian_stats(a), *gaussian_stats(b))


def diversity(emb: np.ndarray, pairs: int = 300, seed: int = 0) -> float:
    """Mean distance over `pairs` random pairs of distinct motions (fewer when the set is small).

    Pairs are consecutive entries of a random permutation (wrapping around), so no motion is
    paired with itself and at most len(emb) pairs are drawn.
    """
    n = len(emb)
    if n < 2:
        return float("nan")
    k = min(pairs, n)
    order = np.random.default_rng(seed).permutation(n)
    a, b = order[:k], np.roll(order, -1)[:k]
    return float(np.linalg.norm(np.asarray(emb[a], np.float64) - emb[b], axis=1).mean())


def multimodality(groups: list) -> float:
    """Mean pairwise distance within each group (motions for one caption), averaged over groups."""
    means = []
    for g in groups:
        g = np.asarray(g, np.float64)
        if len(g) < 2:
            continue
        d = distance_matrix(g, g)
        means.append(d[np.triu_indices(len(g), 1)].mean())
    return float(np.mean(means)) if means else float("nan")


# -- physical metrics -------------------------------------------------------------------------------
def _as_list(joints) -> list:
    if isinstance(joints, np.ndarray) and joints.ndim == 3:
        return [joints]
    return list(joints)


def foot_skate(joints, height: float = SKATE_HEIGHT, speed: float = SKATE_SPEED) -> float:
    """Share of frame transitions in which a foot near the floor slides.

    A transition t -> t+1 skates when, for either foot (joints 10/11), the foot is below `height`
    in both frames and moves more than `speed` metres horizontally (XZ). Pooled over all motions:
    skating transitions / all transitions.
    """
    skating = total = 0
    for j in _as_list(joints):
        feet = np.asarray(j, np.float64)[:, list(FOOT_JOINTS)]  # [T, 2, 3]
        if len(feet) < 2:
            continue
        low = (feet[1:, :, 1] < height) & (feet[:-1, :, 1] < height)
        step = np.linalg.norm(feet[1:, :, [0, 2]] - feet[:-1, :, [0, 2]], axis=-1)
        skating += int((low & (step > speed)).any(-1).sum())
        total += len(feet) - 1
    return skating / total if total else float("nan")


def floor_penetration(joints) -> float:
    """Mean depth (centimetres) of the lowest joint below the floor y = 0, over all frames.

    Frames with every joint above the floor count as 0, so this mixes how often and how deep.
    Real data is 0 by construction (the dataset puts each clip's lowest point on the floor).
    """
    depths = [np.maximum(0.0, -np.asarray(j, np.float64)[..., 1].min(-1)) for j in _as_list(joints)]
    return float(np.concatenate(depths).mean() * 100.0) if depths else float("nan")


def jitter(joints, fps: float = 20.0) -> float:
    """Mean joint acceleration magnitude (m/s^2): second finite differences, all joints and frames."""
    accs = []
    for j in _as_list(joints):
        j = np.asarray(j, np.float64)
        if len(j) < 3:
            continue
        accs.append(np.linalg.norm(j[2:] - 2.0 * j[1:-1] + j[:-2], axis=-1).ravel())
    return float(np.concatenate(accs).mean() * fps * fps) if accs else float("nan")
