"""One request end to end: the Request as a dict or JSON text, the keyword generate() as a wrapper
that builds the same Request, the resolved request returned with every take, and a run driven a
stage at a time from Python (prepare / step / finish / cancel)."""

import json
import pathlib
import threading

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
MODEL = REPO / "models" / "motionclr-default.safetensors"
A = "a person walks forward then waves the right hand"


@pytest.fixture(scope="module")
def engine(motionclr_module, minilm_path):
    if not MODEL.exists():
        pytest.skip(f"{MODEL} is missing (the bundled default model)")
    return motionclr_module.Engine(MODEL)


def _same(a, b):
    for key in ("features", "normalized", "joints"):
        assert a[key].tobytes() == b[key].tobytes(), key


def test_a_request_dict_runs_as_the_keywords_do(engine):
    kw = dict(frames=40, steps=3, seed=5, edits=[{"type": "emphasize", "word": "waves", "scale": 1.5}])
    by_keywords = engine.generate(A, **kw)
    by_request = engine.run({"prompts": [A], **kw})
    _same(by_keywords, by_request)
    assert by_keywords["request"] == by_request["request"]
    # The JSON text form is the same request.
    _same(by_request, engine.run(json.dumps({"prompts": A, **kw})))


def test_the_result_carries_the_resolved_request_and_replays(engine):
    first = engine.generate(A, frames=32, steps=2, seed=3)
    req = first["request"]
    assert req["guidance"] == pytest.approx(engine.default_guidance)  # from the model file
    assert req["sampler"] != "auto"
    assert req["prompts"] == [A] and req["frames"] == 32 and req["seed"] == 3
    assert engine.request({"prompts": [A], "frames": 32, "steps": 2, "seed": 3}) == req
    _same(first, engine.run(req))
    # A variation is the stored request with one key changed.
    other = engine.run({**req, "seed": 4})
    assert other["joints"].tobytes() != first["joints"].tobytes()


def test_request_keys_are_strict(engine, motionclr_module):
    with pytest.raises(motionclr_module.Error, match="request.guidence: unknown key"):
        engine.run({"prompts": [A], "guidence": 2.0})
    with pytest.raises(motionclr_module.Error, match="request.frames: expected an integer"):
        engine.request({"frames": "40"})
    with pytest.raises(motionclr_module.Error, match="NaN"):
        engine.run({"prompts": [A], "guidance": float("nan")})
    with pytest.raises(motionclr_module.Error, match="a dict or a JSON string"):
        engine.run([A])
    defaults = engine.request()
    assert defaults["frames"] == 120 and defaults["steps"] == 10 and defaults["prompts"] == []


def test_prepare_step_finish_equals_generate(engine):
    req = {"prompts": [A, A], "frames": 40, "steps": 3, "seed": 2,
           "edits": [{"type": "erase", "word": "waves", "rows": [1], "anchor": 0, "frames": [10, 30]}]}  # fmt: skip
    seen = []
    run = engine.prepare(req, progress=lambda done, total: seen.append((done, total)))
    assert run.progress == (0, 3) and not run.done
    while not run.done:
        run.step()
    staged = run.finish()
    assert seen == [(1, 3), (2, 3), (3, 3)]
    _same(staged, engine.run(req))
    assert staged["request"] == run.request


def test_cancel_from_another_thread_stops_a_prepared_run(engine, motionclr_module):
    run = engine.prepare({"prompts": [A], "frames": 40, "steps": 4})
    run.step()
    t = threading.Thread(target=run.cancel)
    t.start()
    t.join()
    with pytest.raises(motionclr_module.Cancelled):
        run.step()
    assert run.cancelled and run.progress == (1, 4)
    token = motionclr_module.CancelToken()
    token.cancel()
    with pytest.raises(motionclr_module.Cancelled):
        engine.run({"prompts": [A], "frames": 40, "steps": 2}, cancel=token)


def test_reference_motions_travel_beside_the_request(engine):
    feats = engine.generate(A, frames=33, steps=2)["features"][0]
    req = {"prompts": [A, A], "frames": 33, "steps": 2, "edits": {"type": "style", "reference": 0, "row": 1}}
    out = engine.run(req, reference_motions={0: feats})
    assert np.allclose(out["features"][0], feats, atol=1e-4)  # the reference row is the motion
