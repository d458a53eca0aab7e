"""The MJCF model and the state mapping against the toolkit's model (issue 13, item 1)."""

import jax
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from semiquad_jax import model  # noqa: E402
from semiquad_jax.engine import build_model, mjcf_xml, mujoco_state, mujoco_torque, toolkit_state  # noqa: E402
from semiquad_jax.engine.contact import Debounced  # noqa: E402
from semiquad_jax.engine.mjcf import ContactSettings, FloorStep  # noqa: E402
from semiquad_jax.params import RobotParams  # noqa: E402

# A non-default, asymmetric-in-links parameter set catches swapped indices that Table 1's
# symmetric values would hide (both legs stay identical, as the toolkit's one model assumes).
PARAMS = RobotParams(
    mass=(0.5, 3.0, 7.0, 3.0, 0.5),
    length=(0.16, 0.14, 0.40, 0.14, 0.16),
    com=(0.07, 0.05, 0.20, 0.05, 0.07),
    inertia=(0.003, 0.005, 0.3, 0.005, 0.003),
)
LEG = {"hind": ("hind", "front"), "front": ("front", "hind")}


def _states(n=4, seed=0):
    rng = np.random.default_rng(seed)
    base = np.array([2.2, -1.3, -0.9, -0.9, -1.3])
    return [(base + 0.3 * rng.normal(size=5), rng.normal(size=5)) for _ in range(n)]


def _site_kinematics(m, d, name):
    jac = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jac, None, d.site(name).id)
    return d.site(name).xpos[[0, 2]].copy(), (jac @ d.qvel)[[0, 2]]


def _velocity_map(params, q, stance):
    """T (7×5): MuJoCo's qvel for unit toolkit rates, the stance foot fixed (linear in q̇)."""
    return np.stack([mujoco_state(params, q, e, stance)[1] for e in np.eye(5)], axis=1)


@pytest.mark.parametrize("stance", ["hind", "front"])
def test_positions_and_velocities_match_toolkit(stance):
    m = build_model(PARAMS)
    d = mujoco.MjData(m)
    s, w = LEG[stance]
    names = [
        f"{s}_foot_site",
        f"{s}_knee_site",
        f"{s}_hip_site",
        f"{w}_hip_site",
        f"{w}_knee_site",
        f"{w}_foot_site",
    ]
    for q, qd in _states():
        foot_x = 0.37
        d.qpos[:], d.qvel[:] = mujoco_state(PARAMS, q, qd, stance, foot_x)
        mujoco.mj_forward(m, d)
        pos, vel = jax.jvp(lambda x: model.joint_positions(PARAMS, x), (q,), (qd,))
        pos = np.asarray(pos) + np.array([foot_x, 0.0])
        for i, name in enumerate(names):
            p_mj, v_mj = _site_kinematics(m, d, name)
            np.testing.assert_allclose(p_mj, pos[i], atol=1e-9, err_msg=name)
            np.testing.assert_allclose(v_mj, np.asarray(vel)[i], atol=1e-9, err_msg=name)
        q_back, qd_back = toolkit_state(d.qpos, d.qvel, stance)
        np.testing.assert_allclose(q_back, q, atol=1e-12)
        np.testing.assert_allclose(qd_back, qd, atol=1e-12)


def test_total_mass_and_inertia_parameters():
    m = build_model(PARAMS)
    assert mujoco.mj_getTotalmass(m) == pytest.approx(PARAMS.total_mass, rel=1e-12)
    assert m.nu == 4 and np.allclose(m.actuator_ctrlrange, [[-40.0, 40.0]] * 4)


@pytest.mark.parametrize("stance", ["hind", "front"])
def test_mass_matrix_and_gravity_with_the_stance_foot_fixed(stance):
    """Tᵀ M_MuJoCo T = M(q) and Tᵀ qfrc_bias(q̇ = 0) = G(q): the chain with its foot pinned."""
    m = build_model(PARAMS)
    d = mujoco.MjData(m)
    for q, _ in _states(3, seed=1):
        d.qpos[:], d.qvel[:] = mujoco_state(PARAMS, q, np.zeros(5), stance)
        mujoco.mj_forward(m, d)
        dense = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, dense)
        t = _velocity_map(PARAMS, q, stance)
        np.testing.assert_allclose(t.T @ dense @ t, np.asarray(model.mass_matrix(PARAMS, q)), atol=1e-9)
        np.testing.assert_allclose(t.T @ d.qfrc_bias, np.asarray(model.gravity_vector(PARAMS, q)), atol=1e-9)


@pytest.mark.parametrize("stance", ["hind", "front"])
def test_motor_torques_do_the_toolkits_virtual_work(stance):
    """Tᵀ qfrc_actuator = B u: the motors apply the toolkit's u on q2..q5."""
    m = build_model(PARAMS)
    d = mujoco.MjData(m)
    q, _ = _states(1, seed=2)[0]
    u = np.array([3.0, -7.0, 11.0, -13.0])
    d.qpos[:], d.qvel[:] = mujoco_state(PARAMS, q, np.zeros(5), stance)
    d.ctrl[:] = mujoco_torque(u, stance)
    mujoco.mj_forward(m, d)
    t = _velocity_map(PARAMS, q, stance)
    np.testing.assert_allclose(t.T @ d.qfrc_actuator, np.concatenate([[0.0], u]), atol=1e-12)


def test_contact_settings_reach_the_model():
    c = ContactSettings(timestep=1e-4, solref=(0.002, 1.0))
    m = build_model(contact=c, friction=0.55)
    assert m.opt.timestep == 1e-4 and m.opt.impratio == 100.0
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    foot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "hind_foot")
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert m.geom_priority[foot] > m.geom_priority[floor]
    assert m.geom_friction[foot][0] == 0.55
    np.testing.assert_allclose(m.geom_solref[foot], [0.002, 1.0])
    # The foot centre at z = 0 just touches the floor lowered by the radius.
    assert m.geom_pos[floor][2] == pytest.approx(-m.geom_size[foot][0])


def test_floor_step_and_bad_input():
    m = build_model(floor_step=FloorStep(0.4, 0.44, 0.005))
    top = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor_step")
    assert m.geom_pos[top][2] + m.geom_size[top][2] == pytest.approx(0.005 - ContactSettings().foot_radius)
    with pytest.raises(ValueError, match="timestep"):
        ContactSettings(timestep=0.0)
    with pytest.raises(ValueError, match="solref"):  # MuJoCo would clamp it to 2 time steps
        ContactSettings(timestep=1e-4, solref=(1.5e-4, 1.0))
    with pytest.raises(ValueError, match="friction"):
        mjcf_xml(friction=-1.0)
    with pytest.raises(ValueError, match="stance"):
        toolkit_state(np.zeros(7), np.zeros(7), "left")


def test_debounce_ignores_chatter_and_keeps_the_onset():
    flag = Debounced(False, hold=0.002)
    times = np.arange(1, 60) * 1e-4
    raw = [True, False] * 5 + [True] * 49  # 1 ms of chatter, then a steady contact from t = 1.1 ms
    changes = [t for t, r in zip(times, raw, strict=True) if flag.update(r, t)]
    assert len(changes) == 1 and flag.on
    assert flag.onset == pytest.approx(times[10])
    assert changes[0] == pytest.approx(times[10] + 0.002)
