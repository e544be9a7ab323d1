"""Shared fixtures: the repo on sys.path, the converted MiniLM encoder, small random models."""

import pathlib
import sys

import pytest
import torch

REPO = pathlib.Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
SHARED = REPO.parent / "shared" / "data"
MINILM = REPO / "models" / "minilm-l6-v2.safetensors"
BANDAI_ARCHIVE = SHARED / "bandai-namco" / "bandai-namco-train.tar.xz"


def small_bandai_build(work: pathlib.Path, clips: int, compositions: int, stops: int) -> pathlib.Path:
    """A real dataset build (training.data.build_dataset) of the archive's first `clips` clips,
    under `work`; the calling test skips when ../shared is absent."""
    if not BANDAI_ARCHIVE.exists():
        pytest.skip(f"{BANDAI_ARCHIVE} is absent: this test needs ../shared next to the repository")
    from training.data.build_dataset import build
    from training.eval.clips import extract_sample

    source = extract_sample(BANDAI_ARCHIVE, work / "bn", clips)
    return build(source, work / "built", n_compositions=compositions, seed=3, n_stops=stops)


def randomize(model: torch.nn.Module, seed: int = 0, scale: float = 0.05) -> torch.nn.Module:
    """Replaces every parameter (the zero-initialised ones too) with small random values.

    The reference zero-initialises several layers; testing on those would compare zeros."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if (
                name.endswith("norm.weight")
                or name.endswith("_ln.weight")
                or ".norm1.weight" in name
                or ".norm2.weight" in name
            ):
                p.copy_(1.0 + scale * torch.randn(p.shape, generator=g))
            else:
                p.copy_(scale * torch.randn(p.shape, generator=g) * (3.0 / max(1, p.shape[-1])) ** 0.5 * 4)
    return model


@pytest.fixture(scope="session")
def minilm_path() -> pathlib.Path:
    if not MINILM.exists():
        pytest.fail(f"{MINILM} is missing: build first (bash native/tools/build.sh converts it)")
    return MINILM


@pytest.fixture(scope="session")
def motionclr_module():
    try:
        import motionclr
    except ImportError as exc:  # the test command sets PYTHONPATH=build/python
        pytest.fail(
            f"the native module is not importable ({exc}); build with native/tools/build.sh and "
            "run with PYTHONPATH=build/python"
        )
    return motionclr


@pytest.fixture(scope="session")
def motionclr_testing(motionclr_module):
    """The test-only bindings (internals for parity checks), built beside the package with the tests."""
    try:
        import _motionclr_testing
    except ImportError as exc:
        pytest.fail(f"the test-only module is not importable ({exc}); build with the tests (native/tools/build.sh)")
    return _motionclr_testing


@pytest.fixture(scope="session")
def small_model_file(tmp_path_factory, minilm_path):
    """A small random MotionCLR exported as float32 next to a copy-free link to the encoder."""
    import numpy as np

    from training.model.io import export_model
    from training.model.motionclr import MotionCLR, MotionCLRConfig

    cfg = MotionCLRConfig(
        base_dim=32, dim_mults=(1, 2), time_dim=32, text_latent_dim=32, text_ff=64, text_layers=2, dropout=0.0
    )
    model = randomize(MotionCLR(cfg).eval())
    out = tmp_path_factory.mktemp("models") / "small.safetensors"
    rng = np.random.default_rng(0)
    mean = rng.normal(size=263).astype(np.float32) * 0.1
    std = (0.5 + rng.random(263)).astype(np.float32)
    export_model(model, out, mean, std, "f32", {"model_name": "random-small-test"})
    (out.parent / "minilm-l6-v2.safetensors").symlink_to(minilm_path)
    return out, model, mean, std
