"""PyTorch side of `motionclr bench --vs-torch`: one guided generation with the reference model.

Prints one JSON line {"torch_s": ..., "peak_rss_mb": ..., "text_encoder": ..., "precision": ...}.
Same prompt, frames, steps, sampler, thread count and precision as the C++ run; the time covers
text encoding and the sampler loop, not loading.

Text encoder: the model file's config says which. "minilm" uses the MiniLM reference
(training/model/text_encoders.py); "clip" (a file written by training.convert_official) builds CLIP's
text transformer (training/model/clip_text.py) from the file's `clip_model.` tensors and tokenizes with
clip-anytorch's SimpleTokenizer.

Precision: "fp32" computes in float32 (16-bit weight files are widened to float32 at load, as the
reference always did). "bf16" runs the text encoder and every network forward under
torch.autocast("cpu", dtype=torch.bfloat16): the weights stay float32 in memory and PyTorch casts
the operands of each linear / convolution / matmul to bfloat16 per call (float32 accumulation in
oneDNN); normalisations, softmax and the sampler's arithmetic stay float32.
"""

import argparse
import contextlib
import json
import pathlib
import resource
import time

import torch

from training.model.diffusion import sample
from training.model.motionclr import MotionCLR, MotionCLRConfig

CLIP_PREFIX = "clip_model."
SKIPPED = ("unet.time_mlp.0.pe",)  # the fixed sinusoidal table is not stored


def load_model(path: pathlib.Path):
    """The reference MotionCLR (float32, eval) and its text encoder for an engine model file."""
    from safetensors import safe_open

    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
        if meta.get("format") != "motionclr":
            raise SystemExit(f"{path}: not a MotionCLR safetensors file (format={meta.get('format')!r})")
        cfg = MotionCLRConfig.from_dict(json.loads(meta["config"]))
        # known_actions.* is the file's vocabulary (training/coverage.py), data rather than weights.
        state = {k: f.get_tensor(k).float() for k in f.keys() if not k.startswith(("meta.", "known_actions."))}
    clip_state = {k[len(CLIP_PREFIX) :]: state.pop(k) for k in list(state) if k.startswith(CLIP_PREFIX)}
    model = MotionCLR(cfg)
    missing, unexpected = model.load_state_dict(state, strict=False)
    missing = [k for k in missing if k not in SKIPPED]
    if missing or unexpected:
        raise SystemExit(f"{path}: missing {missing[:5]} unexpected {unexpected[:5]}")
    if cfg.text_encoder == "clip":
        from training.model.clip_text import ClipEncoder, ClipTextTransformer

        if not clip_state:
            raise SystemExit(f"{path}: text encoder 'clip' but no {CLIP_PREFIX} tensors in the file")
        clip = ClipTextTransformer(ClipTextTransformer.config_from_state_dict(clip_state))
        # text_projection and logit_scale are not stored (MotionCLR never uses them).
        missing, unexpected = clip.load_state_dict(clip_state, strict=False)
        missing = [k for k in missing if k not in ("text_projection", "logit_scale")]
        if missing or unexpected:
            raise SystemExit(f"{path}: CLIP tensors missing {missing[:5]} unexpected {unexpected[:5]}")
        enc = ClipEncoder(clip.eval())
    else:
        from training.model.text_encoders import MiniLMEncoder

        enc = MiniLMEncoder(max_tokens=cfg.max_tokens)
    return model.eval(), enc, cfg.text_encoder


class _Autocast(torch.nn.Module):
    """The network with each forward under bf16 autocast; x0 comes back as float32 for the sampler."""

    def __init__(self, model: MotionCLR):
        super().__init__()
        self.model = model
        self.cfg = model.cfg

    def forward_with_cfg(self, *args, **kwargs):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return self.model.forward_with_cfg(*args, **kwargs).float()

    def forward(self, *args, **kwargs):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return self.model(*args, **kwargs).float()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=pathlib.Path, required=True)
    p.add_argument("--frames", type=int, default=196)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--sampler", default="dpmpp")
    p.add_argument("--precision", choices=("fp32", "bf16"), default="fp32")
    p.add_argument("--prompt", default="a person walks forward, then waves the right hand.")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    model, enc, text_encoder = load_model(a.model)
    if a.sampler == "auto":  # the engine's "auto": the file's default_sampler, else dpmpp
        from safetensors import safe_open

        with safe_open(str(a.model), framework="pt") as f:
            a.sampler = (f.metadata() or {}).get("default_sampler", "dpmpp")
    bf16 = a.precision == "bf16"
    net = _Autocast(model) if bf16 else model
    gen = torch.Generator().manual_seed(1)

    def run(steps):
        text_scope = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
        with torch.inference_mode():
            with text_scope:
                feats, _ = enc.encode([a.prompt])
                cond = model.encode_text(feats)
            sample(net, cond.float(), a.frames, steps, a.sampler, 2.5, gen)

    run(1)  # warm-up, as the C++ side does
    best = min(_timed(run, a.steps) for _ in range(2))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"torch_s": best, "peak_rss_mb": rss, "text_encoder": text_encoder, "precision": a.precision}))


def _timed(fn, *args) -> float:
    t = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t


if __name__ == "__main__":
    main()
