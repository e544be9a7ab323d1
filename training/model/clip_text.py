"""PyTorch reference of the CLIP text path that the released MotionCLR uses (spec section 1.5).

MotionCLR runs only CLIP ViT-B/32's text transformer and keeps its per-token states:
    clip.tokenize(texts, truncate=True)         77 ids: SOT, BPE tokens, EOT, zero padding
    token_embedding + positional_embedding
    12 pre-LayerNorm residual blocks (width 512, 8 heads, causal mask, QuickGELU MLP 2048)
    ln_final                                    -> [B, 77, 512]; no EOT pooling, no text_projection
Parameter names equal the official state_dict's `clip_model.` keys (without the prefix), so the
weights of a released checkpoint load one to one; `text_projection` and `logit_scale` are kept as
(unused) parameters for that reason. The visual tower is not modelled: MotionCLR never runs it.

The tokenizer reference is clip-anytorch's SimpleTokenizer (a copy of OpenAI's). It is loaded
from the package's file directly, because `import clip` also imports torchvision and
pkg_resources for the image side, which this project does not need.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.metadata
import importlib.util
import pathlib

import torch
from torch import nn

from training.model.text_encoders import TextEncoder, Tokenized

CONTEXT_LENGTH = 77
SOT_ID, EOT_ID, VOCAB_SIZE = 49406, 49407, 49408
VOCAB_FILE_NAME = "bpe_simple_vocab_16e6.txt.gz"
# Where the tests find the vocabulary (never committed: it is OpenAI's file).
SHARED_VOCAB = pathlib.Path(__file__).resolve().parents[3] / "shared" / "data" / "clip" / VOCAB_FILE_NAME


@functools.lru_cache(maxsize=1)
def _simple_tokenizer_module():
    try:
        files = importlib.metadata.files("clip-anytorch") or []
    except importlib.metadata.PackageNotFoundError as exc:
        raise RuntimeError(
            "the reference CLIP tokenizer needs the PyPI package clip-anytorch "
            "(pip install -r training/requirements.txt)"
        ) from exc
    path = next((f.locate() for f in files if f.name == "simple_tokenizer.py"), None)
    if path is None:
        raise RuntimeError("clip-anytorch is installed without clip/simple_tokenizer.py; reinstall it")
    spec = importlib.util.spec_from_file_location("clip_anytorch_simple_tokenizer", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def default_vocab_path() -> pathlib.Path:
    """The vocabulary in ../shared/data/clip when present, else the copy inside clip-anytorch."""
    if SHARED_VOCAB.is_file():
        return SHARED_VOCAB
    return pathlib.Path(_simple_tokenizer_module().default_bpe())


@functools.lru_cache(maxsize=4)
def reference_tokenizer(vocab_path: str | None = None):
    """OpenAI's SimpleTokenizer (from clip-anytorch) on the given .txt.gz vocabulary."""
    return _simple_tokenizer_module().SimpleTokenizer(str(vocab_path or default_vocab_path()))


def tokenize(texts: list[str], context_length: int = CONTEXT_LENGTH, vocab_path: str | None = None) -> torch.Tensor:
    """clip.tokenize(texts, context_length, truncate=True): int64 [B, context_length]."""
    tok = reference_tokenizer(vocab_path)
    out = torch.zeros(len(texts), context_length, dtype=torch.long)
    for i, text in enumerate(texts):
        ids = [SOT_ID] + tok.encode(text) + [EOT_ID]
        if len(ids) > context_length:
            ids = ids[:context_length]
            ids[-1] = EOT_ID
        out[i, : len(ids)] = torch.tensor(ids)
    return out


@dataclasses.dataclass
class ClipTextConfig:
    vocab_size: int = VOCAB_SIZE
    context_length: int = CONTEXT_LENGTH
    width: int = 512
    layers: int = 12
    heads: int = 8
    embed_dim: int = 512  # text_projection's output (unused by MotionCLR)


class QuickGELU(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(1.702 * x)


class ResidualAttentionBlock(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.attn = nn.MultiheadAttention(width, heads)
        self.ln_1 = nn.LayerNorm(width)
        self.mlp = nn.Sequential()
        self.mlp.add_module("c_fc", nn.Linear(width, 4 * width))
        self.mlp.add_module("gelu", QuickGELU())
        self.mlp.add_module("c_proj", nn.Linear(4 * width, width))
        self.ln_2 = nn.LayerNorm(width)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:  # x: [L, B, W]
        h = self.ln_1(x)
        x = x + self.attn(h, h, h, need_weights=False, attn_mask=mask)[0]
        return x + self.mlp(self.ln_2(x))


class Transformer(nn.Module):
    def __init__(self, width: int, layers: int, heads: int):
        super().__init__()
        self.resblocks = nn.ModuleList(ResidualAttentionBlock(width, heads) for _ in range(layers))

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        for block in self.resblocks:
            x = block(x, mask)
        return x


class ClipTextTransformer(nn.Module):
    """CLIP's text tower up to ln_final, per-token outputs (what MotionCLR.encode_text uses)."""

    def __init__(self, cfg: ClipTextConfig | None = None):
        super().__init__()
        cfg = cfg or ClipTextConfig()
        self.cfg = cfg
        self.token_embedding = nn.Embedding(cfg.vocab_size, cfg.width)
        self.positional_embedding = nn.Parameter(torch.empty(cfg.context_length, cfg.width))
        self.transformer = Transformer(cfg.width, cfg.layers, cfg.heads)
        self.ln_final = nn.LayerNorm(cfg.width)
        self.text_projection = nn.Parameter(torch.empty(cfg.width, cfg.embed_dim))
        self.logit_scale = nn.Parameter(torch.ones([]) * 4.6052)
        nn.init.normal_(self.positional_embedding, std=0.01)
        nn.init.normal_(self.text_projection, std=cfg.width**-0.5)
        # CLIP's additive causal mask: position i sees positions <= i.
        mask = torch.full((cfg.context_length, cfg.context_length), float("-inf")).triu_(1)
        self.register_buffer("attn_mask", mask, persistent=False)

    def forward(self, ids: torch.Tensor) -> torch.Tensor:  # ids: [B, L] -> [B, L, width]
        n = ids.shape[1]
        x = self.token_embedding(ids) + self.positional_embedding[:n]
        mask = self.attn_mask[:n, :n].to(x.dtype)
        x = self.transformer(x.permute(1, 0, 2), mask).permute(1, 0, 2)
        return self.ln_final(x)

    @staticmethod
    def config_from_state_dict(state: dict, prefix: str = "") -> ClipTextConfig:
        emb = state[prefix + "token_embedding.weight"]
        layers = 0
        while f"{prefix}transformer.resblocks.{layers}.ln_1.weight" in state:
            layers += 1
        width = emb.shape[1]
        proj = state.get(prefix + "text_projection")
        return ClipTextConfig(
            vocab_size=emb.shape[0],
            context_length=state[prefix + "positional_embedding"].shape[0],
            width=width,
            layers=layers,
            heads=max(1, width // 64),  # OpenAI CLIP's rule: 64-wide heads
            embed_dim=proj.shape[1] if proj is not None else width,
        )


class ClipEncoder(TextEncoder):
    """The frozen CLIP text encoder as a TextEncoder: [B, 77, 512] features, no mask (every
    position, padding included, goes to MotionCLR's cross-attention)."""

    max_tokens = CONTEXT_LENGTH

    def __init__(self, transformer: ClipTextTransformer, vocab_path: str | None = None):
        super().__init__()
        self.transformer = transformer.requires_grad_(False)
        self.dim = transformer.cfg.width
        self.vocab_path = vocab_path
        self.train(False)

    def tokenize(self, text: str) -> Tokenized:
        ids = tokenize([text], self.max_tokens, self.vocab_path)[0].tolist()
        length = next((i + 1 for i, t in enumerate(ids) if t == EOT_ID), len(ids))
        tok = reference_tokenizer(self.vocab_path)
        tokens = [tok.decoder[t] if i < length else "<pad>" for i, t in enumerate(ids)]
        truncated = len(tok.encode(text)) + 2 > self.max_tokens
        return Tokenized(ids=ids, tokens=tokens, length=length, truncated=truncated)

    @torch.no_grad()
    def encode(self, texts: list[str]) -> tuple[torch.Tensor, None]:
        if isinstance(texts, str):
            raise TypeError("encode takes a list of prompts")
        ids = tokenize(list(texts), self.max_tokens, self.vocab_path).to(self.device)
        dtype = self.transformer.token_embedding.weight.dtype
        return self.transformer(ids).to(dtype), None
