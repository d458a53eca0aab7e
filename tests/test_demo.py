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
    design = written["stages"]["design"]
    assert design["ranked_by"] in ("robustness", "cost")
    control = written["stages"]["control"]
    if design["exit_code"] == 0 and design["ranked_by"] == "robustness" and design["result"]["saved"]:
        assert control["source"] == "the ranking's"  # the ranked gait's own controller, not built twice
    # A tiny search may hand a poorly conditioned gait to the controller stage: it must then fail
    # with a one-line CLI error (exit 2) and the demo must go on; when it succeeds, the reference
    # gain must be verified stabilising.
    assert control["exit_code"] in (0, 2)
    if control["exit_code"] == 0:
        assert summary["stages"]["control"]["result"]["spectral_radius_reference"] < 1.0
    else:
        assert control["error"]
    assert "closedloop" in written["stages"] and "mujoco" in written["stages"]
    if control["exit_code"] == 0:  # the batched closed loops, their survival map, the MuJoCo walk
        loops = written["stages"]["closedloop"]
        assert loops["exit_code"] == 0 and set(loops["runs"]) == {"-0.2", "-0.1", "+0.0", "+0.1", "+0.2"}
        assert loops["law"] == control["result"]["default_law"]
        assert (tmp_path / "survival_map.png").stat().st_size > 0
        walk = written["stages"]["mujoco"]
        assert walk["exit_code"] == 0 and walk["steps_requested"] == 10 and 0 <= walk["steps_walked"] <= 10
