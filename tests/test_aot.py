"""Start-up of `semiquad simulate` (issue 14): the stored artifacts of `semiquad_jax.aot` give the
results of plain `jax.jit`, are reloaded without tracing in a fresh process, are ignored once
stale, ship current with the package; the command and `import semiquad_jax` import only what
they need."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from semiquad_jax import aot

ROOT = Path(__file__).resolve().parents[1]

# A small function with a LAPACK call (a linear solve, as lineax's in the event root finds: a
# loaded executable's LAPACK kernels need jaxlib's LAPACK set up, else the process crashes).
PROGRAM = textwrap.dedent(
    """
    import json, sys
    import semiquad_jax  # float64
    import jax, jax.numpy as jnp, numpy as np
    from semiquad_jax import aot

    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    traced = []

    def fn(a, b):
        traced.append(1)
        return {"x": jnp.linalg.solve(a, b), "n": (jnp.sum(a * a), jnp.max(b))}

    a = jnp.asarray(np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]]))
    b = jnp.asarray(np.array([1.0, -2.0, 0.25]))
    out = aot.exported_call("test_solve", fn, (a, b), static_key="v1")
    traced_by_call = len(traced)
    ref = jax.jit(fn)(a, b)
    leaves = lambda t: [np.asarray(x).tolist() for x in jax.tree_util.tree_leaves(t)]
    print(json.dumps({"out": leaves(out), "ref": leaves(ref), "traced": traced_by_call,
                      "keys": sorted(out), "full_scipy_linalg": "scipy.linalg" in sys.modules}))
    """
)


def _run(code: str, *args: str, env: dict | None = None) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})},
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_artifacts_give_the_jit_result_and_reload_without_tracing(tmp_path):
    """First process: traces, exports, compiles, stores; second: loads the executable (no trace)
    and runs it; both bit for bit the result of `jax.jit`."""
    first = _run(PROGRAM, str(tmp_path))
    folder = tmp_path / "semiquad_export"
    assert len(list(folder.glob("test_solve-*.export"))) == 1
    assert len(list(folder.glob("test_solve-*.xla"))) == 1
    assert first["traced"] == 1 and first["out"] == first["ref"] and first["keys"] == ["n", "x"]
    second = _run(PROGRAM, str(tmp_path))
    assert second["traced"] == 0, "the stored executable was not used"
    assert second["out"] == second["ref"] == first["ref"]


def test_a_stale_export_is_not_used(tmp_path):
    """An export whose recorded source files or library versions differ from the current ones
    is ignored (and so traced again)."""
    import jax.numpy as jnp

    path = aot.write_export("test_stale", lambda x: {"y": 2.0 * x}, (jnp.ones(3),), "k", tmp_path)
    assert aot._read_export(path) is not None
    header, payload = aot._unpack(path.read_bytes())
    assert "aot.py" in header["sources"] and header["libraries"]["jax"]

    def rewrite(edit):
        h = json.loads(json.dumps(header))
        edit(h)
        stale = tmp_path / "stale.export"
        stale.write_bytes(json.dumps(h).encode() + b"\n" + path.read_bytes().partition(b"\n")[2])
        return aot._read_export(stale)

    assert rewrite(lambda h: None) is not None  # the rewrite itself keeps it valid
    assert rewrite(lambda h: h["sources"].update({"aot.py": "0" * 64})) is None
    assert rewrite(lambda h: h["sources"].update({"no_such_module.py": "0" * 64})) is None
    assert rewrite(lambda h: h["libraries"].update({"diffrax": "0.0.0"})) is None
    assert rewrite(lambda h: h.update({"format": -1})) is None


def test_shipped_exports_are_current(thesis_gaits):
    """The exports in semiquad_jax/data/aot were traced from the current sources, and one is
    the published gait's in thesis mode (the first `semiquad simulate` of it then compiles but
    does not trace).  Stale after a change to the simulator or the metrics: run `make aot`."""
    from semiquad_jax.summary import _cycle_call, verification_config

    shipped = sorted(aot.SHIPPED_DIR.glob("*.export"))
    stale = [p.name for p in shipped if aot._read_export(p) is None]
    assert shipped and not stale, f"stale shipped exports {stale}: run `make aot`"
    name, _, args, static_key = _cycle_call(thesis_gaits["2_velocity_small"], verification_config("thesis"))
    assert (aot.SHIPPED_DIR / f"{name}-{aot._slot(name, static_key, args)}.export") in shipped


HEAVY = (
    "diffrax",
    "optimistix",
    "lineax",
    "optax",
    "cvxpy",
    "clarabel",
    "casadi",
    "mujoco",
    "matplotlib",
    "scipy.optimize",
    "semiquad_jax.full",
    "semiquad_jax.design",
    "semiquad_jax.control",
    "semiquad_jax.engine",
)


def test_import_semiquad_jax_loads_its_names_lazily():
    code = textwrap.dedent(
        f"""
        import json, sys
        import semiquad_jax as sq
        before = [m for m in {HEAVY!r} if m in sys.modules]
        names = {{n: getattr(sq, n).__module__ for n in sq.__all__}}
        print(json.dumps({{"before": before, "names": names, "x64": __import__("jax").config.jax_enable_x64}}))
        """
    )
    out = _run(code)
    assert out["before"] == [] and out["x64"]
    assert set(out["names"]) >= {"Gait", "simulate_reduced", "simulate_full", "gait_metrics", "RobotParams"}
    assert all(module.startswith("semiquad_jax.") for module in out["names"].values())


def test_simulate_imports_only_what_it_needs(thesis_gaits_file, thesis_gaits):
    """`semiquad simulate` of a gait with a current export imports neither the other layers nor
    diffrax (warm it loads the executable; cold it compiles the shipped export), and its metrics
    are bit for bit those of the cycle jitted in-process without any artifact."""
    code = textwrap.dedent(
        f"""
        import contextlib, io, json, sys
        from semiquad_jax import cli
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            rc = cli.main(["simulate", {str(thesis_gaits_file)!r}, "--id", "2_velocity_small",
                           "--impact", "thesis", "--json"])
        print(json.dumps({{"rc": rc, "out": json.loads(buf.getvalue()),
                           "heavy": [m for m in {HEAVY!r} if m in sys.modules]}}))
        """
    )
    out = _run(code)
    assert out["rc"] == 0 and out["heavy"] == []
    from semiquad_jax.metrics import metrics_to_json
    from semiquad_jax.summary import _reduced_cycle_metrics, verification_config

    config = verification_config("thesis")
    _, raw, _, _ = _reduced_cycle_metrics(thesis_gaits["2_velocity_small"], config, keep_solution=True)
    expected = json.loads(json.dumps(metrics_to_json(raw)))
    assert out["out"]["status"] == "ok"
    assert {key: out["out"][key] for key in expected} == expected


@pytest.mark.parametrize("argv", [["simulate", "--help"], ["--help"]])
def test_help_lists_the_commands(argv, capsys):
    from semiquad_jax import cli

    with pytest.raises(SystemExit):
        cli.main(argv)
    text = capsys.readouterr().out
    assert ("--impact" in text) if argv[0] == "simulate" else ("design" in text and "simulate" in text)
