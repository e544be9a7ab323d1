"""PyTorch side of `motionclr bench --vs-torch`: one guided generation with the reference model.

Prints one JSON line {"torch_s": ..., "peak_rss_mb": ...}. Same prompt, frames, steps, sampler and
thread count as the C++ run; the time covers text encoding and the sampler loop, not loading.
"""

import argparse
import json
import pathlib
import resource
import time

import torch

from training.diffusion import sample
from training.export import load_exported
from training.text_encoders import MiniLMEncoder


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--model", type=pathlib.Path, required=True)
    p.add_argument("--frames", type=int, default=196)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--sampler", default="dpmpp")
    p.add_argument("--prompt", default="a person walks forward, then waves the right hand.")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    model, _, _, _ = load_exported(a.model)
    enc = MiniLMEncoder(max_tokens=model.cfg.max_tokens)
    gen = torch.Generator().manual_seed(1)

    def run(steps):
        with torch.inference_mode():
            feats, _ = enc.encode([a.prompt])
            sample(model, model.encode_text(feats), a.frames, steps, a.sampler, 2.5, gen)

    run(1)  # warm-up, as the C++ side does
    best = min(_timed(run, a.steps) for _ in range(2))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"torch_s": best, "peak_rss_mb": rss}))


def _timed(fn, *args) -> float:
    t = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t


if __name__ == "__main__":
    main()
