"""A reduced `semiquad demo`: every stage runs and the listed files are written."""

import json

import pytest

from semiquad_jax.demo import run_demo


@pytest.mark.slow
def test_reduced_demo_writes_its_files(tmp_path):
    summary = run_demo(tmp_path, starts=4, steps=5, quick=True)
    for name in ("gait.json", "summary.json", "phase_portrait.png", "joints.png", "torques.png", "walk.gif"):
        path = tmp_path / name
        assert path.exists() and path.stat().st_size > 0, name
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written["stages"]["verify"]["status"] == "ok"  # designed or bundled: a rigid cycle that completes
    assert written["stages"]["control"]["exit_code"] == 0
    assert summary["stages"]["control"]["result"]["spectral_radius_reference"] < 1.0
    assert "closedloop" in written["stages"]
