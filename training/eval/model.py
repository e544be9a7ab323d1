"""The contrastive text-motion evaluator and its safetensors file.

Text side: frozen MiniLM per-token features [B, 32, 384] (training.model.text_encoders.MiniLMEncoder)
-> linear -> bidirectional GRU over the real tokens only -> MLP -> unit vector.
Motion side: the 263-d features without the 4 foot-contact channels (contacts are a thresholded
function of the positions, and generated contacts are often inconsistent with the motion, so the
evaluator should judge the motion itself), normalised with the training set's mean/std, then a
per-frame projection, two stride-2 temporal convolutions (frames / 4), a 2-layer transformer with
sinusoidal positions, a masked mean -> MLP -> unit vector.

Both encoders ignore padding exactly (masked convolutions and attention, a packed GRU), so an
embedding does not depend on what else shares its batch. Unit-length embeddings make the InfoNCE
logits cosine similarities; the evaluation metrics then use Euclidean distances between them (the
ranking is the same as by cosine).

File layout (models/evaluator.safetensors): every parameter under its state_dict name, plus
`meta.mean` / `meta.std` (float32 [259]) and `__metadata__` "format" = "motionclr-evaluator",
"config" = EvaluatorConfig as JSON, "training" = JSON notes written by the trainer.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from torch.nn.utils.rnn import pack_padded_sequence

FORMAT = "motionclr-evaluator"
DEFAULT_PATH = pathlib.Path(__file__).resolve().parents[2] / "models" / "evaluator.safetensors"
MOTION_FEATS = 259  # 263 minus the 4 foot-contact channels at the end


@dataclasses.dataclass
class EvaluatorConfig:
    motion_feats: int = MOTION_FEATS
    text_dim: int = 384
    max_tokens: int = 32
    frame_proj: int = 128
    conv_channels: int = 128
    motion_layers: int = 2
    motion_heads: int = 4
    text_proj: int = 192
    text_hidden: int = 128
    embed_dim: int = 128
    dropout: float = 0.1
    unit_length: int = 4  # the motion encoder downsamples by 4; lengths are multiples of it
    max_frames: int = 196
    fps: int = 20

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> EvaluatorConfig:
        from training.config import strict_from_dict

        return strict_from_dict(cls, d, "evaluator")


def eval_length(frames: int, cfg: EvaluatorConfig | None = None) -> int:
    """Frames the evaluator looks at: the clip's length capped at max_frames, rounded down to 4."""
    cfg = cfg or EvaluatorConfig()
    return min(frames, cfg.max_frames) // cfg.unit_length * cfg.unit_length


def _head(cin: int, hidden: int, out: int, dropout: float) -> nn.Sequential:
    return nn.Sequential(nn.Linear(cin, hidden), nn.LeakyReLU(0.2), nn.Dropout(dropout), nn.Linear(hidden, out))


def _sinusoid(n: int, dim: int) -> torch.Tensor:
    pos = torch.arange(n, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-np.log(10000.0) / dim))
    pe = torch.zeros(n, dim)
    pe[:, 0::2] = torch.sin(pos * freq)
    pe[:, 1::2] = torch.cos(pos * freq)
    return pe


def _bigru_last(gru: nn.GRU, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """Concatenated final states of both directions, each at the sequence's own last real step."""
    packed = pack_padded_sequence(x, lengths.cpu().clamp(min=1), batch_first=True, enforce_sorted=False)
    _, h = gru(packed)  # [2, B, H], already in the input's batch order
    return torch.cat([h[0], h[1]], dim=-1)


class TextEncoderNet(nn.Module):
    def __init__(self, cfg: EvaluatorConfig):
        super().__init__()
        self.proj = nn.Linear(cfg.text_dim, cfg.text_proj)
        self.gru = nn.GRU(cfg.text_proj, cfg.text_hidden, batch_first=True, bidirectional=True)
        self.head = _head(2 * cfg.text_hidden, 2 * cfg.text_hidden, cfg.embed_dim, cfg.dropout)

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        x = F.leaky_relu(self.proj(tokens), 0.2)
        return F.normalize(self.head(_bigru_last(self.gru, x, mask.sum(1))), dim=-1)


class MotionEncoderNet(nn.Module):
    def __init__(self, cfg: EvaluatorConfig):
        super().__init__()
        c = cfg.conv_channels
        # A per-frame projection to 128 channels first keeps the convolutions cheap on CPU.
        self.frame = nn.Linear(cfg.motion_feats, cfg.frame_proj)
        # kernel 4, stride 2, padding 1 maps T -> T/2 exactly for even T
        self.conv1 = nn.Conv1d(cfg.frame_proj, c, 4, 2, 1)
        self.conv2 = nn.Conv1d(c, c, 4, 2, 1)
        # A small transformer over the downsampled frames sees the whole clip, so the order of the
        # parts of a composition ("walks, then waves") is visible; a GRU would do the same but its
        # backward pass is several times slower on CPU.
        self.register_buffer("pos", _sinusoid(cfg.max_frames // cfg.unit_length + 1, c), persistent=False)
        # Dropout only in the heads: on CPU, dropout's random masks over whole sequences cost as much
        # as the layers themselves.
        layer = nn.TransformerEncoderLayer(c, cfg.motion_heads, 2 * c, 0.0, batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, cfg.motion_layers, enable_nested_tensor=False)
        self.head = _head(c, 2 * c, cfg.embed_dim, cfg.dropout)

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """x: normalised [B, T, motion_feats] with zeros after each length; lengths multiples of 4."""
        # Padded frames must enter the first convolution as zeros, like its own zero padding.
        valid = torch.arange(x.shape[1], device=x.device)[None] < lengths.to(x.device)[:, None]
        h = (F.leaky_relu(self.frame(x), 0.2) * valid[..., None].to(x.dtype)).permute(0, 2, 1)
        for conv, factor in ((self.conv1, 2), (self.conv2, 4)):
            h = F.leaky_relu(conv(h), 0.2)
            # Zero the outputs past each sequence's end: the next convolution then sees exactly the
            # zero padding it would see on the unpadded sequence.
            valid = torch.arange(h.shape[-1], device=h.device)[None] < (lengths.to(h.device) // factor)[:, None]
            h = h * valid[:, None].to(h.dtype)
        h = h.permute(0, 2, 1) + self.pos[: h.shape[-1]]
        h = self.transformer(h, src_key_padding_mask=~valid)
        w = valid[..., None].to(h.dtype)
        pooled = (h * w).sum(1) / w.sum(1).clamp(min=1.0)
        return F.normalize(self.head(pooled), dim=-1)


class Evaluator(nn.Module):
    def __init__(self, cfg: EvaluatorConfig, mean: np.ndarray | None = None, std: np.ndarray | None = None):
        super().__init__()
        self.cfg = cfg
        self.text = TextEncoderNet(cfg)
        self.motion = MotionEncoderNet(cfg)
        self.logit_scale = nn.Parameter(torch.tensor(float(np.log(1 / 0.07))))
        mean = np.zeros(cfg.motion_feats, np.float32) if mean is None else np.asarray(mean, np.float32)
        std = np.ones(cfg.motion_feats, np.float32) if std is None else np.asarray(std, np.float32)
        self.register_buffer("mean", torch.from_numpy(mean[: cfg.motion_feats].copy()))
        self.register_buffer("std", torch.from_numpy(std[: cfg.motion_feats].copy()))

    def normalise(self, features: np.ndarray) -> np.ndarray:
        """De-normalised features [T, 263] (or [T, 259]) -> the evaluator's input [T, 259]."""
        f = np.asarray(features, np.float32)[:, : self.cfg.motion_feats]
        return (f - self.mean.numpy()) / self.std.numpy()

    # -- batched inference -----------------------------------------------------------------------
    @torch.no_grad()
    def embed_motions(self, motions: list, batch: int = 64) -> np.ndarray:
        """De-normalised features [T_i, 263] -> embeddings [N, embed_dim]; each motion is cut to
        eval_length (its first frames) so callers should crop first if they want another window."""
        self.eval()
        out = np.zeros((len(motions), self.cfg.embed_dim), np.float32)
        order = sorted(range(len(motions)), key=lambda i: len(motions[i]))  # similar lengths, less padding
        for s in range(0, len(order), batch):
            idx = order[s : s + batch]
            lengths = [eval_length(len(motions[i]), self.cfg) for i in idx]
            if min(lengths) < self.cfg.unit_length:
                raise ValueError(f"motions need at least {self.cfg.unit_length} frames")
            x = torch.zeros(len(idx), max(lengths), self.cfg.motion_feats)
            for r, (i, n) in enumerate(zip(idx, lengths)):
                x[r, :n] = torch.from_numpy(self.normalise(motions[i][:n]))
            out[idx] = self.motion(x, torch.tensor(lengths)).numpy()
        return out

    @torch.no_grad()
    def embed_token_features(self, tokens: torch.Tensor, mask: torch.Tensor, batch: int = 256) -> np.ndarray:
        self.eval()
        chunks = [self.text(tokens[s : s + batch].float(), mask[s : s + batch]) for s in range(0, len(tokens), batch)]
        return torch.cat(chunks).numpy() if chunks else np.zeros((0, self.cfg.embed_dim), np.float32)

    @torch.no_grad()
    def embed_texts(self, captions: list, encoder=None, batch: int = 128) -> np.ndarray:
        """Captions -> embeddings through the frozen MiniLM encoder (created when not given)."""
        if encoder is None:
            from training.model.text_encoders import MiniLMEncoder

            encoder = MiniLMEncoder(max_tokens=self.cfg.max_tokens)
        feats, masks = [], []
        for s in range(0, len(captions), batch):
            f, m = encoder.encode(list(captions[s : s + batch]))
            feats.append(f)
            masks.append(m)
        if not feats:
            return np.zeros((0, self.cfg.embed_dim), np.float32)
        return self.embed_token_features(torch.cat(feats), torch.cat(masks))


def save_evaluator(model: Evaluator, path: pathlib.Path, training: dict | None = None) -> None:
    from safetensors.torch import save_file

    tensors = {k: v.detach().float().contiguous().cpu() for k, v in model.state_dict().items()}
    tensors["meta.mean"] = tensors.pop("mean")
    tensors["meta.std"] = tensors.pop("std")
    meta = {
        "format": FORMAT,
        "config": model.cfg.to_json(),
        "training": json.dumps(training or {}, sort_keys=True),
        # Trained on the Bandai-Namco data, so the weights carry its licence.
        "license": "CC BY-NC 4.0 (trained on the Bandai-Namco-Research-Motiondataset, CC BY-NC 4.0)",
        "attribution": "Bandai Namco Research Inc., Bandai-Namco-Research-Motiondataset",
    }
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata=meta)


def load_evaluator(path: pathlib.Path | None = None) -> tuple[Evaluator, dict]:
    """The evaluator in eval mode and its metadata (config and training notes, parsed)."""
    from safetensors import safe_open

    path = pathlib.Path(path or DEFAULT_PATH)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no evaluator (train one: python -m training.eval.train_evaluator)")
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
        if meta.get("format") != FORMAT:
            raise ValueError(f"{path}: not an evaluator file (format={meta.get('format')!r})")
        state = {k: f.get_tensor(k) for k in f.keys()}
    cfg = EvaluatorConfig.from_dict(json.loads(meta["config"]))
    model = Evaluator(cfg, state.pop("meta.mean").numpy(), state.pop("meta.std").numpy())
    model.load_state_dict(state, strict=False)
    missing = set(model.state_dict()) - set(state) - {"mean", "std"}
    if missing:
        raise ValueError(f"{path}: missing tensors {sorted(missing)[:5]}")
    return model.eval(), {"config": json.loads(meta["config"]), "training": json.loads(meta.get("training", "{}"))}
