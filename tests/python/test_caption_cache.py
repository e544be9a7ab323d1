"""The trainer's caption feature cache (training/trainer.py CaptionFeatures): a changed caption
set encodes only its new captions and reuses the rest from the caches already on disk."""

import torch

from training.trainer import CaptionFeatures


def test_a_changed_caption_set_reuses_the_earlier_features(tmp_path, capsys):
    first = ["A person walks forward.", "somebody kicks", "waving the right hand"]
    a = CaptionFeatures(first, "minilm", 32, tmp_path)
    assert a.features.shape == (3, 32, 384) and a.features.dtype == torch.float16
    second = sorted(first[:2] + ["A person."])  # one caption gone, one new
    capsys.readouterr()
    b = CaptionFeatures(second, "minilm", 32, tmp_path)
    assert "2 from earlier caches, 1 encoded" in capsys.readouterr().out
    fresh = CaptionFeatures(second, "minilm", 32, tmp_path / "fresh")  # everything encoded anew
    assert torch.equal(b.features, fresh.features)
    for c in first[:2]:
        assert torch.equal(b.lookup([c]), a.lookup([c]))
    # The set itself is cached: loading it again encodes nothing and gives the same features.
    capsys.readouterr()
    again = CaptionFeatures(second, "minilm", 32, tmp_path)
    assert capsys.readouterr().out == "" and torch.equal(again.features, b.features)
    # Another length is another encoding: nothing is reused across max_tokens.
    other = CaptionFeatures(second, "minilm", 16, tmp_path)
    assert other.features.shape == (3, 16, 384)
