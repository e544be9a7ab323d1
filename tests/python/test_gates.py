"""The default-model replacement gates (training/eval/gates.py): the bars are applied, not only
printed. A random model must fail the probe's bars; a bad --skip is refused before any work."""

import json

import pytest

from training.eval import gates


def test_unknown_stage_is_refused(tmp_path):
    model = tmp_path / "m.safetensors"
    model.write_bytes(b"x")
    with pytest.raises(SystemExit) as e:
        gates.main(["--model", str(model), "--skip", "probe,evaluate"])
    assert e.value.code == 2


def test_a_random_model_fails_the_probe_bars(small_model_file, motionclr_module, tmp_path, capsys):
    out = tmp_path / "gates.json"
    code = gates.main(["--model", str(small_model_file[0]), "--threads", "1", "--skip", "eval128,eval256,effects",
                       "--json", str(out)])  # fmt: skip
    assert code == 1
    result = json.loads(out.read_text())
    assert not result["passed"] and result["skipped"] == ["effects", "eval128", "eval256"]
    probe_rows = [r for r in result["rows"] if r["gate"].startswith("probe")]
    assert len(probe_rows) == 2
    assert all(0.0 <= r["value"] <= 1.0 for r in probe_rows)
    overall = probe_rows[0]
    assert overall["pass"] == (overall["value"] >= 0.9)
    assert not all(r["pass"] for r in probe_rows), "a random model should not do what the probe's sentences say"
    assert "not every bar holds" in capsys.readouterr().out
