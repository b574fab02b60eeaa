"""The long studies (``make slow``; excluded from ``make test``)."""

import json

import pytest

from ara_jax.app.main import find_configs_dir, main


@pytest.mark.slow
def test_tune_paper_improves_held_out_tracking(tmp_path):
    """experiments/tune_paper.toml: the held-out settled error at least halves (about 1 min)."""
    cfg = find_configs_dir().parent / "tune_paper.toml"
    assert main(["tune", str(cfg), "--out", str(tmp_path / "t")]) == 0
    m = json.loads((tmp_path / "t" / "tuned.json").read_text())["metrics"]
    before = m["before"]["validate"]["rms_error_settled_mean"]
    after = m["after"]["validate"]["rms_error_settled_mean"]
    assert m["after"]["validate"]["diverged"] == 0
    assert after < 0.5 * before, (before, after)


@pytest.mark.slow
def test_payload_sweep_adaptive_beats_robust(tmp_path):
    """experiments/payload_sweep.toml: the adaptive controller's worst case beats the robust one's
    median over payload 0-2 kg and Coulomb 10-40 N m."""
    import numpy as np

    from ara_jax.app.payload import payload_study

    res = payload_study(
        tmp_path, find_configs_dir().parent / "payload_sweep.toml", progress=lambda *_: None
    )
    worst_adaptive = np.max(res["adaptive_rbf"][1].metrics["rms_error_settled"])
    median_robust = np.median(res["robust"][1].metrics["rms_error_settled"].max(axis=1))
    assert worst_adaptive < median_robust
