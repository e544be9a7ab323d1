"""PyTorch reference implementation of MotionCLR (spec: shared docs/motionclr-spec.md, section 1).

This is the model the trainer optimises and the numerical reference the native engine is
compared against. Parameter names equal the official state_dict keys, so an official
checkpoint maps one to one (the frozen text encoder is kept outside this module).

Quirks reproduced on purpose (each is a spec item, not an accident):
- GroupNorm is applied per frame: [B, C, T] is viewed as [(B*T), C] before the norm.
- The timestep enters only the first conv of each block, as FiLM x*(1+scale)+shift.
- Attention has no output projection; there is no norm before the FFN.
- Unconditional rows skip cross-attention; an all-unconditional batch skips self-attention too.
- Time is zero-padded on the right to a multiple of 2**levels and cropped afterwards.
- The network predicts x0; classifier-free guidance is applied to the x0 predictions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
from collections.abc import Callable

import torch
from torch import nn
from torch.nn import functional as F


@dataclasses.dataclass
class MotionCLRConfig:
    input_feats: int = 263
    base_dim: int = 512
    dim_mults: tuple = (2, 2, 2, 2)
    time_dim: int = 512
    text_latent_dim: int = 256
    text_dim: int = 384  # width of the frozen encoder's per-token features (CLIP: 512)
    max_tokens: int = 32  # token budget of the frozen encoder (CLIP: 77)
    text_encoder: str = "minilm"  # "minilm" or "clip"
    num_heads: int = 8
    text_heads: int = 4
    text_ff: int = 2048
    text_layers: int = 4
    n_groups: int = 8
    kernel_size: int = 5
    # FFN hidden width per CLR block, as a multiple of its channels (the paper's 4). A fine-tune may
    # grow it: the new channels start at zero output (training/grow.py), so the model is unchanged.
    ffn_mult: int = 4
    # An action adapter (docs/training.md "An action adapter"): FFN hidden channels from
    # adapter_from * channels on are switched on only for prompts whose nearest known action (the
    # file's vocabulary) is one of adapter_actions; elsewhere the model is exactly its first
    # adapter_from * channels, i.e. the model it was grown from. 0: no adapter.
    adapter_from: int = 0
    adapter_actions: tuple = ()
    # The adapter's own output layer: a second 1x1 conv from the last block to the features, added
    # to final_conv's output where the adapter is on (zero at first, like every new FFN channel).
    # Why: with final_conv kept as the base's, every output lies in the range the base learned for
    # its own motions, and a high kick is not in it (docs/training.md "An action adapter").
    adapter_output: bool = False
    dropout: float = 0.1
    cond_mask_prob: float = 0.1
    pe_len: int = 5000
    fps: int = 20
    max_frames: int = 196

    @property
    def levels(self) -> int:
        return len(self.dim_mults)

    @property
    def dims(self) -> list:
        return [self.input_feats] + [self.base_dim * m for m in self.dim_mults]

    def to_json(self) -> str:
        d = dataclasses.asdict(self)
        d["dim_mults"] = list(self.dim_mults)
        if d["ffn_mult"] == 4:  # the standard width: the same config text as files before the key existed
            del d["ffn_mult"]
        if not d["adapter_from"]:  # likewise without an adapter
            del d["adapter_from"], d["adapter_actions"]
        else:
            d["adapter_actions"] = list(self.adapter_actions)
        if not d["adapter_output"]:
            del d["adapter_output"]
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict, section: str = "model") -> MotionCLRConfig:
        """Refuses a key it has no field for, naming it (a config's "model" section, or the
        "config" metadata of an exported file): a dropped misspelt key trains or loads another
        network than the one written down."""
        from training.config import strict_from_dict

        cfg = strict_from_dict(cls, d, section)
        cfg.adapter_actions = tuple(cfg.adapter_actions)
        cfg.check_adapter()
        return cfg

    def check_adapter(self) -> None:
        if not self.adapter_from and not self.adapter_actions:
            return
        if not 1 <= self.adapter_from < self.ffn_mult:
            raise ValueError(
                f"model.adapter_from must be in 1..ffn_mult-1 ({self.ffn_mult - 1}), got {self.adapter_from}"
            )
        if not self.adapter_actions or not all(isinstance(a, str) and a for a in self.adapter_actions):
            raise ValueError("model.adapter_actions must list the vocabulary actions that switch the adapter on")


def release_config() -> MotionCLRConfig:
    """The official release architecture (506.8 M trainable parameters), CLIP text path."""
    return MotionCLRConfig(text_encoder="clip", text_dim=512, max_tokens=77)


# An attention hook sees every post-softmax probability tensor and may return a replacement.
# Signature: hook(kind: "self"|"cross", layer: int, probs [rows, H, Tq, Tk], rows: LongTensor) -> probs
AttentionHook = Callable[[str, int, torch.Tensor, torch.Tensor], torch.Tensor | None]

# A q/k/v hook sees the projected queries, keys and values before the logits and may return
# replacements (the q/k/v edits: style transfer, example-based shuffles, time shift).
# Signature: hook(kind, layer, q [rows, Tq, C], k [rows, Tk, C], v [rows, Tk, C], rows) -> (q, k, v) | None
QKVHook = Callable[
    [str, int, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None,
]


class TimestepEmbedder(nn.Module):
    """Fixed sinusoidal table indexed by the integer timestep; sin/cos interleaved."""

    def __init__(self, dim: int, max_len: int):
        super().__init__()
        pe = torch.zeros(max_len, dim)
        position = torch.arange(0, max_len, dtype=torch.float).unsqueeze(1)
        div_term = torch.exp(torch.arange(0, dim, 2).float() * (-math.log(10000.0) / dim))
        pe[:, 0::2] = torch.sin(position * div_term)
        pe[:, 1::2] = torch.cos(position * div_term)
        self.register_buffer("pe", pe)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.pe[t]


class PerFrameGroupNorm(nn.GroupNorm):
    """GroupNorm over the channels of each frame separately (the official code's layout)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: [B, C, T]
        b, c, t = x.shape
        y = super().forward(x.permute(0, 2, 1).reshape(b * t, c))
        return y.reshape(b, t, c).permute(0, 2, 1)


class Rearrange(nn.Module):
    """[B, 2C] -> [B, 2C, 1]; parameter-free, kept so module indices match the official keys."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.unsqueeze(-1)


class Conv1dAdaGNBlock(nn.Module):
    def __init__(self, cin: int, cout: int, k: int, groups: int):
        super().__init__()
        self.block = nn.Conv1d(cin, cout, k, padding=k // 2)
        self.group_norm = PerFrameGroupNorm(groups, cout)
        self.act = nn.Mish()

    def forward(self, x, scale, shift):
        x = self.group_norm(self.block(x))
        return self.act(x * (1 + scale) + shift)


class Conv1dBlock(nn.Module):
    def __init__(self, cin: int, cout: int, k: int, groups: int):
        super().__init__()
        self.block = nn.Conv1d(cin, cout, k, padding=k // 2)
        self.norm = PerFrameGroupNorm(groups, cout)
        self.act = nn.Mish()

    def forward(self, x):
        return self.act(self.norm(self.block(x)))


class ResidualTemporalBlock(nn.Module):
    def __init__(self, cin: int, cout: int, cfg: MotionCLRConfig):
        super().__init__()
        self.blocks = nn.ModuleList(
            [
                Conv1dAdaGNBlock(cin, cout, cfg.kernel_size, cfg.n_groups),
                Conv1dBlock(cout, cout, cfg.kernel_size, cfg.n_groups),
            ]
        )
        self.time_mlp = nn.Sequential(nn.Mish(), nn.Linear(cfg.time_dim, 2 * cout), Rearrange())
        self.dropout = nn.Dropout(cfg.dropout)
        self.residual_conv = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()
        nn.init.zeros_(self.time_mlp[1].weight)
        nn.init.zeros_(self.time_mlp[1].bias)
        nn.init.zeros_(self.blocks[1].block.weight)
        nn.init.zeros_(self.blocks[1].block.bias)

    def forward(self, x, temb):  # x: [B, Cin, T]
        scale, shift = self.time_mlp(temb).chunk(2, dim=1)
        out = self.blocks[0](x, scale, shift)
        out = self.dropout(self.blocks[1](out))
        return out + self.residual_conv(x)


class _Attention(nn.Module):
    """Multi-head attention without output projection; calls the hooks on q/k/v and on the probabilities."""

    kind = ""

    def __init__(self, dim: int, kv_dim: int, heads: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(dim)
        self.query = nn.Linear(dim, dim)
        self.key = nn.Linear(kv_dim, dim)
        self.value = nn.Linear(kv_dim, dim)
        self.dropout = nn.Dropout(dropout)
        self.layer_index = -1  # set by the U-Net: forward order 0..(number of blocks - 1)
        self.hook: AttentionHook | None = None
        self.qkv_hook: QKVHook | None = None

    def attend(self, q, k, v, rows):  # q: [R, Tq, C], k/v: [R, Tk, C]
        if self.qkv_hook is not None:
            replaced = self.qkv_hook(self.kind, self.layer_index, q, k, v, rows)
            if replaced is not None:
                q, k, v = replaced
        r, tq, c = q.shape
        h = self.heads
        d = c // h
        qh = q.reshape(r, tq, h, d).transpose(1, 2)
        kh = k.reshape(r, -1, h, d).transpose(1, 2)
        vh = v.reshape(r, -1, h, d).transpose(1, 2)
        logits = qh @ kh.transpose(-1, -2) / math.sqrt(d)
        probs = self.dropout(logits.softmax(dim=-1))
        if self.hook is not None:
            replaced = self.hook(self.kind, self.layer_index, probs, rows)
            if replaced is not None:
                probs = replaced
        return (probs @ vh).transpose(1, 2).reshape(r, tq, c)


class SelfAttention(_Attention):
    kind = "self"

    def __init__(self, dim, heads, dropout):
        super().__init__(dim, dim, heads, dropout)

    def forward(self, x, rows):  # x: [B, T, C]
        xn = self.norm(x)
        return self.attend(self.query(xn), self.key(xn), self.value(xn), rows)


class CrossAttention(_Attention):
    kind = "cross"

    def __init__(self, dim, text_dim, heads, dropout):
        super().__init__(dim, text_dim, heads, dropout)
        self.text_norm = nn.LayerNorm(text_dim)

    def forward(self, x, text, rows):  # x: [R, T, C], text: [R, N, Dt]
        tn = self.text_norm(text)
        return self.attend(self.query(self.norm(x)), self.key(tn), self.value(tn), rows)


class ResidualCLRAttentionLayer(nn.Module):
    def __init__(self, dim, cfg: MotionCLRConfig):
        super().__init__()
        self.self_attention = SelfAttention(dim, cfg.num_heads, cfg.dropout)
        self.cross_attention = CrossAttention(dim, cfg.text_latent_dim, cfg.num_heads, cfg.dropout)

    def forward(self, x, text, cond_indices):  # x: [B, C, T]
        if self.training and torch.is_grad_enabled():
            return self._forward_training(x, text, cond_indices)
        if cond_indices.numel() == 0:
            return x  # the official code skips the whole sub-layer, self-attention included
        h = x.permute(0, 2, 1)
        all_rows = torch.arange(h.shape[0], device=h.device)
        h = h + self.self_attention(h, all_rows)
        hc = h[cond_indices]
        hc = hc + self.cross_attention(hc, text[cond_indices], cond_indices)
        h = h.clone()
        h[cond_indices] = hc
        return h.permute(0, 2, 1)

    def _forward_training(self, x, text, cond_indices):
        """The same function as forward, with every parameter in the autograd graph.

        Unconditional rows skip cross-attention, and a micro-batch of only unconditional rows
        skips the whole sub-layer; under DistributedDataParallel those skipped parameters would
        get no gradient on one rank while another rank reduces them, which DDP rejects. Here the
        skipped parts are computed and added with weight zero: the outputs are those of forward
        (x + 0 * y == x for finite y), the gradients of the skipped parts are zero, and DDP sees
        every parameter take part, so it runs without find_unused_parameters.
        """
        h = x.permute(0, 2, 1)
        rows = torch.arange(h.shape[0], device=h.device)
        keep = torch.zeros(h.shape[0], 1, 1, device=h.device, dtype=h.dtype)
        keep[cond_indices] = 1.0
        if cond_indices.numel() == 0:
            unused = self.self_attention(h, rows).sum() + self.cross_attention(h, text, rows).sum()
            return x + 0.0 * unused
        h = h + self.self_attention(h, rows)
        h = h + keep * self.cross_attention(h, text, rows)
        return h.permute(0, 2, 1)


class FFN(nn.Module):
    def __init__(self, dim, dropout, mult: int = 4, adapter_from: int = 0):
        super().__init__()
        self.adapter_begin = adapter_from * dim  # first adapter channel (0: none)
        self.gate = None  # [B] per-row factor of the adapter channels; None: all on (as trained)
        self.linear1 = nn.Linear(dim, mult * dim)
        self.linear2 = nn.Linear(mult * dim, dim)
        self.activation = nn.GELU()
        self.dropout = nn.Dropout(dropout)
        nn.init.zeros_(self.linear2.weight)
        nn.init.zeros_(self.linear2.bias)

    def forward(self, x):  # x: [B, C, T]
        h = x.permute(0, 2, 1)
        a = self.activation(self.linear1(h))
        if self.gate is not None and self.adapter_begin:
            keep = torch.ones(a.shape[0], 1, a.shape[2], dtype=a.dtype, device=a.device)
            keep[:, :, self.adapter_begin :] = self.gate.to(a)[:, None, None]
            a = a * keep
        h = h + self.linear2(self.dropout(a))
        return h.permute(0, 2, 1)


class CLRBlock(nn.Module):
    def __init__(self, cin, cout, cfg: MotionCLRConfig):
        super().__init__()
        self.conv1d = ResidualTemporalBlock(cin, cout, cfg)
        self.clr_attn = ResidualCLRAttentionLayer(cout, cfg)
        self.ffn = FFN(cout, cfg.dropout, cfg.ffn_mult, cfg.adapter_from)

    def forward(self, x, temb, text, cond_indices):
        x = self.conv1d(x, temb)
        x = self.clr_attn(x, text, cond_indices)
        return self.ffn(x)


class Downsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.Conv1d(dim, dim, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = nn.ConvTranspose1d(cin, cout, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)


class CondUnet1D(nn.Module):
    def __init__(self, cfg: MotionCLRConfig):
        super().__init__()
        dims = cfg.dims
        pairs = list(zip(dims[:-1], dims[1:]))
        td = cfg.time_dim
        self.time_mlp = nn.Sequential(
            TimestepEmbedder(td, cfg.pe_len), nn.Linear(td, td * 4), nn.Mish(), nn.Linear(td * 4, td)
        )
        self.downs = nn.ModuleList(
            nn.ModuleList([CLRBlock(a, b, cfg), CLRBlock(b, b, cfg), Downsample1d(b)]) for a, b in pairs
        )
        mid = dims[-1]
        self.mid_block1 = CLRBlock(mid, mid, cfg)
        self.mid_block2 = CLRBlock(mid, mid, cfg)
        self.ups = self._build_ups(pairs, cfg)
        self.final_conv = nn.Conv1d(dims[1], cfg.input_feats, 1)
        nn.init.zeros_(self.final_conv.weight)
        nn.init.zeros_(self.final_conv.bias)
        self.adapter_from = cfg.adapter_from
        self.output_gate = None  # [B] per-row factor of final_adapter (see FFN.gate)
        self.final_adapter = nn.Conv1d(dims[1], cfg.input_feats, 1) if cfg.adapter_output else None
        if self.final_adapter is not None:
            nn.init.zeros_(self.final_adapter.weight)
            nn.init.zeros_(self.final_adapter.bias)
        for j, block in enumerate(self.blocks_in_order()):
            block.clr_attn.self_attention.layer_index = j
            block.clr_attn.cross_attention.layer_index = j

    @staticmethod
    def _build_ups(pairs, cfg):
        # Up level i mirrors down level (levels-1-i): Upsample(out->out), then
        # CLRBlock(2*out -> in) and CLRBlock(in -> in), except that the outermost level
        # keeps the first hidden width instead of going back to the input features.
        ups = nn.ModuleList()
        for cin, cout in reversed(pairs):
            target = cout if cin == pairs[0][0] else cin
            ups.append(
                nn.ModuleList([Upsample1d(cout, cout), CLRBlock(2 * cout, target, cfg), CLRBlock(target, target, cfg)])
            )
        return ups

    def blocks_in_order(self) -> list:
        blocks = []
        for level in self.downs:
            blocks += [level[0], level[1]]
        blocks += [self.mid_block1, self.mid_block2]
        for level in self.ups:
            blocks += [level[1], level[2]]
        return blocks

    def forward(self, x, t, text, cond_indices):  # x: [B, F, T]
        temb = self.time_mlp(t)
        skips = []
        for b1, b2, down in self.downs:
            x = b1(x, temb, text, cond_indices)
            x = b2(x, temb, text, cond_indices)
            skips.append(x)
            x = down(x)
        x = self.mid_block1(x, temb, text, cond_indices)
        x = self.mid_block2(x, temb, text, cond_indices)
        for up, b1, b2 in self.ups:
            x = up(x)
            x = torch.cat([x, skips.pop()], dim=1)
            x = b1(x, temb, text, cond_indices)
            x = b2(x, temb, text, cond_indices)
        out = self.final_conv(x)
        if self.final_adapter is not None:
            extra = self.final_adapter(x)
            if self.output_gate is not None and self.adapter_from:
                extra = extra * self.output_gate.to(extra)[:, None, None]
            out = out + extra
        return out


class MotionCLR(nn.Module):
    """The trainable MotionCLR: text head + conditional U-Net. The frozen text encoder is external.

    Inputs are normalised features x [B, T, F], integer timesteps [B] and the frozen encoder's
    per-token features [B, N, text_dim]; the output is the predicted clean motion x0 [B, T, F].
    """

    def __init__(self, cfg: MotionCLRConfig):
        super().__init__()
        self.cfg = cfg
        self.embed_text = nn.Linear(cfg.text_dim, cfg.text_latent_dim)
        layer = nn.TransformerEncoderLayer(
            d_model=cfg.text_latent_dim,
            nhead=cfg.text_heads,
            dim_feedforward=cfg.text_ff,
            dropout=cfg.dropout,
            activation="gelu",
        )
        self.textTransEncoder = nn.TransformerEncoder(layer, num_layers=cfg.text_layers, enable_nested_tensor=False)
        self.text_ln = nn.LayerNorm(cfg.text_latent_dim)
        self.unet = CondUnet1D(cfg)

    # -- text ---------------------------------------------------------------------------------
    def encode_text(self, token_features: torch.Tensor, hidden: dict | None = None) -> torch.Tensor:
        """[B, N, text_dim] frozen-encoder features -> [B, N, text_latent_dim] condition tokens.

        hidden: {row: token positions} no token of that row may attend to (the isolating erase of
        docs/editing.md); without it every token, padding included, is read."""
        x = self.embed_text(token_features).permute(1, 0, 2)  # sequence-first, no padding mask
        if hidden and any(len(v) for v in hidden.values()):
            ignore = torch.zeros(x.shape[1], x.shape[0], dtype=torch.bool, device=x.device)
            for row, positions in hidden.items():
                ignore[row, list(positions)] = True
            x = self.textTransEncoder(x, src_key_padding_mask=ignore)
        else:
            x = self.textTransEncoder(x)
        return self.text_ln(x).permute(1, 0, 2)

    # -- attention hooks ------------------------------------------------------------------------
    def attention_layers(self) -> list:
        out = []
        for block in self.unet.blocks_in_order():
            out += [block.clr_attn.self_attention, block.clr_attn.cross_attention]
        return out

    def set_attention_hook(self, hook: AttentionHook | None) -> None:
        for layer in self.attention_layers():
            layer.hook = hook

    @contextlib.contextmanager
    def attention_hooked(self, hook: AttentionHook | None):
        """`with model.attention_hooked(hook):` installs hook for the block and removes it after."""
        self.set_attention_hook(hook)
        try:
            yield self
        finally:
            self.set_attention_hook(None)

    def set_qkv_hook(self, hook: QKVHook | None) -> None:
        """Installs hook on every attention layer (self and cross); None removes it."""
        for layer in self.attention_layers():
            layer.qkv_hook = hook

    # -- action adapter -------------------------------------------------------------------------
    @contextlib.contextmanager
    def adapter_gated(self, gate: torch.Tensor | None):
        """`with model.adapter_gated(g):` runs every FFN with row i's adapter channels times g[i]
        (0: the base model, 1: the whole width), and the adapter's output layer likewise; None
        leaves them all on."""
        ffns = [b.ffn for b in self.unet.blocks_in_order()]
        for f in ffns:
            f.gate = gate
        self.unet.output_gate = gate
        try:
            yield self
        finally:
            for f in ffns:
                f.gate = None
            self.unet.output_gate = None

    # -- forward --------------------------------------------------------------------------------
    def mask_cond_indices(self, batch: int, device, uncond: bool = False) -> torch.Tensor:
        if uncond:
            return torch.zeros(0, dtype=torch.long, device=device)
        if self.training and self.cfg.cond_mask_prob > 0:
            keep = torch.rand(batch, device=device) >= self.cfg.cond_mask_prob
            return torch.nonzero(keep).flatten()
        return torch.arange(batch, device=device)

    def forward_unet(self, x, timesteps, cond, cond_indices):
        t = x.shape[1]
        mult = 2**self.cfg.levels
        pad = (mult - t % mult) % mult
        h = F.pad(x.permute(0, 2, 1), (0, pad))
        out = self.unet(h, timesteps, cond, cond_indices)
        return out[:, :, :t].permute(0, 2, 1)

    def forward(self, x, timesteps, token_features=None, cond=None, uncond=False, cond_indices=None):
        """cond_indices: the conditioned rows, when the caller drew them (training with a teacher,
        which must see the same rows unconditioned); default: drawn here (condition dropout)."""
        if cond is None:
            cond = self.encode_text(token_features)
        if cond_indices is None:
            cond_indices = self.mask_cond_indices(x.shape[0], x.device, uncond)
        return self.forward_unet(x, timesteps, cond, cond_indices)

    def forward_with_cfg(self, x, timesteps, cond, scale: float = 2.5, gate: torch.Tensor | None = None):
        """Guided x0: rows [x; x] where the first half is conditioned and the second is not.
        gate: the adapter factor per row of x (its unconditional copy gets the same)."""
        b = x.shape[0]
        xx = torch.cat([x, x], dim=0)
        tt = torch.cat([timesteps, timesteps], dim=0)
        cc = torch.cat([cond, cond], dim=0)
        with self.adapter_gated(None if gate is None else torch.cat([gate, gate])):
            out = self.forward_unet(xx, tt, cc, torch.arange(b, device=x.device))
        out_cond, out_uncond = out[:b], out[b:]
        return out_uncond + scale * (out_cond - out_uncond)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
