"""An MJCF model of the SemiQuad for MuJoCo, built from :class:`~semiquad_jax.params.RobotParams`.

The model is planar and rooted at the body (link 3): slide x, slide z and a hinge about −y on the
body, then hip → thigh → knee → shank → foot for each leg, all hinges on the same axis −y (so that
positive angles turn x towards z, counter-clockwise as in the toolkit's (x, y) plane with y up).
Leg "hind" hangs from the body's origin (the hip of the stance side in phases 1–2, link 2 and link
1 of the toolkit), leg "front" from the body's far end at l3 along its x axis (links 4 and 5).  The
hind thigh's frame is turned by π, so that all hinge angles vanish when the chain is straight; the
state mapping is then free of offsets (:mod:`semiquad_jax.engine.mapping`).  Centres of mass: link
3 at l3 − s3 from the hind hip, thighs at s from the hip, shanks at s from the knee (the robot is
symmetric, Appendix C; the toolkit uses l − s from the proximal joint for links 1–2).

Point feet are spheres of radius r at the shank tips; the floor plane is lowered by r so that the
foot centre, the toolkit's foot point, rests at z = 0.  Contact settings (docs/model.md §13) make the
contact close to the rigid, inelastic, no-slip one of the toolkit: elliptic cone, large impratio,
Newton with a tight tolerance, dt = 5e-5 s, a stiff and overdamped solref; the feet carry priority 1 so that
their μ (the robot's) is used, not a mix with the floor's default.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..params import RobotParams

__all__ = ["ContactSettings", "FloorStep", "mjcf_xml", "build_model", "LEGS", "JOINTS"]

LEGS = ("hind", "front")
JOINTS = ("root_x", "root_z", "root_pitch", "hind_hip", "hind_knee", "front_hip", "front_knee")
_MIN_INERTIA = 1e-9  # MuJoCo needs a positive inertia; a link with I_i = 0 gets this


@dataclasses.dataclass(frozen=True)
class ContactSettings:
    """MuJoCo solver and foot-contact settings.

    The defaults are docs/model.md §13's, made stiffer and overdamped after the walks of the bundled
    realisable gait (README "MuJoCo"): with solref (0.002, 1), r = 1.5 mm and dt = 1e-4 s every
    landing foot bounced off the floor (8 ms on, 11 ms off) and every step came out 5–10 mm long;
    with solref (0.0003, 2) no foot bounces, and r = 0.5 mm with dt = 5e-5 s brings the rolling of
    the spherical foot (r Δa a stance, counted in the step) below 1 mm a cycle.  The time constant
    stays ≥ 2 time steps, the least MuJoCo accepts without clamping it.

    Arguments:
        timestep: physics step [s], in (0, 0.01].
        cone: "elliptic" or "pyramidal" friction cone.
        impratio: ratio of frictional to normal constraint impedance, ≥ 1.
        solver: "Newton", "CG" or "PGS"; tolerance: its tolerance, > 0; iterations: its limit.
        solref: (time constant [s], damping ratio) of the foot contacts.
        solimp: the five impedance parameters of the foot contacts.
        foot_radius: radius r [m] of the spherical feet, in (0, 0.05].
        noslip_iterations: MuJoCo's no-slip post-solver (0 = off; a comparison setting only).
        integrator: "Euler", "implicitfast", "implicit" or "RK4".
    """

    timestep: float = 5e-5
    cone: str = "elliptic"
    impratio: float = 100.0
    solver: str = "Newton"
    tolerance: float = 1e-10
    iterations: int = 100
    solref: tuple[float, float] = (0.0003, 2.0)
    solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 0.0005, 0.5, 2.0)
    foot_radius: float = 0.0005
    noslip_iterations: int = 0
    integrator: str = "Euler"

    def __post_init__(self):
        if not 0 < self.timestep <= 0.01:
            raise ValueError(f"`timestep` must be in (0, 0.01] s, got {self.timestep}")
        if self.cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"`cone` must be 'elliptic' or 'pyramidal', got {self.cone!r}")
        if not self.impratio >= 1:
            raise ValueError(f"`impratio` must be >= 1, got {self.impratio}")
        if self.solver not in ("Newton", "CG", "PGS"):
            raise ValueError(f"`solver` must be 'Newton', 'CG' or 'PGS', got {self.solver!r}")
        if not self.tolerance > 0 or int(self.iterations) < 1:
            raise ValueError(
                f"`tolerance` must be > 0 and `iterations` >= 1, got {self.tolerance}, {self.iterations}"
            )
        if len(self.solref) != 2 or len(self.solimp) != 5:
            raise ValueError(f"`solref` needs 2 and `solimp` 5 numbers, got {self.solref}, {self.solimp}")
        if self.solref[0] > 0 and self.solref[0] < 2 * self.timestep:
            raise ValueError(
                f"`solref` time constant must be >= 2 time steps ({2 * self.timestep:g} s; MuJoCo "
                f"would clamp it), got {self.solref[0]:g}"
            )
        if not 0 < self.foot_radius <= 0.05:
            raise ValueError(f"`foot_radius` must be in (0, 0.05] m, got {self.foot_radius}")
        if int(self.noslip_iterations) < 0:
            raise ValueError(f"`noslip_iterations` must be >= 0, got {self.noslip_iterations}")
        if self.integrator not in ("Euler", "implicitfast", "implicit", "RK4"):
            raise ValueError(
                f"`integrator` must be Euler, implicitfast, implicit or RK4, got {self.integrator!r}"
            )


@dataclasses.dataclass(frozen=True)
class FloorStep:
    """A patch of floor at height `height` [m] (±) between x_lo and x_hi [m]; level 0 elsewhere."""

    x_lo: float
    x_hi: float
    height: float

    def __post_init__(self):
        if not self.x_lo < self.x_hi:
            raise ValueError(f"FloorStep needs x_lo < x_hi, got {self.x_lo}, {self.x_hi}")
        if not abs(self.height) < 0.2:
            raise ValueError(f"FloorStep `height` must be below 0.2 m in magnitude, got {self.height}")


def _f(x) -> str:
    return " ".join(repr(float(v)) for v in np.atleast_1d(x))


def _link(name, length, com, mass, inertia, rgba):
    """Inertial element and a visual capsule along the body's x axis from 0 to `length`."""
    i = max(float(inertia), _MIN_INERTIA)
    return (
        f'<inertial pos="{_f(com)} 0 0" mass="{_f(mass)}" diaginertia="{_f([i, i, i])}"/>'
        f'<geom name="{name}" type="capsule" fromto="0 0 0 {_f(length)} 0 0" size="0.012" '
        f'contype="0" conaffinity="0" rgba="{rgba}" group="1"/>'
    )


def _leg(side, params, hip_pos, turned, contact, mu):
    """A leg body tree: thigh (hinge at the hip), shank (hinge at the knee), spherical foot."""
    m, ell, s, inertia = (
        np.asarray(v, dtype=float) for v in (params.mass, params.length, params.com, params.inertia)
    )
    thigh, shank = (1, 0) if side == "hind" else (3, 4)
    rgba = "0.2 0.4 0.8 1" if side == "hind" else "0.8 0.25 0.2 1"
    quat = ' quat="0 0 1 0"' if turned else ""  # π about y: the hind thigh points back along the chain
    sr, si = _f(contact.solref), _f(contact.solimp)
    return (
        f'<body name="{side}_thigh" pos="{_f(hip_pos)} 0 0"{quat}>'
        f'<joint name="{side}_hip" type="hinge" axis="0 -1 0"/>'
        + _link(f"{side}_thigh_geom", ell[thigh], s[thigh], m[thigh], inertia[thigh], rgba)
        + f'<body name="{side}_shank" pos="{_f(ell[thigh])} 0 0">'
        f'<joint name="{side}_knee" type="hinge" axis="0 -1 0"/>'
        + _link(f"{side}_shank_geom", ell[shank], s[shank], m[shank], inertia[shank], rgba)
        + f'<site name="{side}_knee_site" pos="0 0 0"/>'
        f'<geom name="{side}_foot" type="sphere" pos="{_f(ell[shank])} 0 0" size="{_f(contact.foot_radius)}" '
        f'contype="1" conaffinity="0" condim="3" priority="1" friction="{_f(mu)} 0.005 0.0001" '
        f'solref="{sr}" solimp="{si}" mass="0" rgba="0.1 0.1 0.1 1"/>'
        f'<site name="{side}_foot_site" pos="{_f(ell[shank])} 0 0"/>'
        "</body></body>"
    )


def _floor(contact: ContactSettings, step: FloorStep | None) -> str:
    r = contact.foot_radius
    common = 'contype="0" conaffinity="1" condim="3" material="grid"'
    if step is None:
        return f'<geom name="floor" type="plane" pos="0 0 {_f(-r)}" size="20 1 0.1" {common}/>'
    # Three boxes of depth 0.5 m: before, on and after the step; their tops at 0, height, 0 (minus r).
    far, half_depth = 100.0, 0.25
    parts = []
    for name, lo, hi, top in (
        ("floor_before", -far, step.x_lo, 0.0),
        ("floor_step", step.x_lo, step.x_hi, step.height),
        ("floor_after", step.x_hi, far, 0.0),
    ):
        cx, hx = 0.5 * (lo + hi), 0.5 * (hi - lo)
        parts.append(
            f'<geom name="{name}" type="box" pos="{_f(cx)} 0 {_f(top - r - half_depth)}" '
            f'size="{_f(hx)} 0.5 {_f(half_depth)}" {common}/>'
        )
    return "".join(parts)


def mjcf_xml(
    params: RobotParams | None = None,
    contact: ContactSettings | None = None,
    friction: float | None = None,
    floor_step: FloorStep | None = None,
) -> str:
    """The MJCF text of the planar SemiQuad (module docstring for the layout).

    Arguments:
        params: robot parameters (default Table 1); masses, lengths, centres of mass, inertias,
            gravity, torque limit (motor ctrlrange ±limit) and μ (the feet's friction).
        contact: solver and contact settings (default :class:`ContactSettings`).
        friction: overrides params.friction for the feet, > 0.
        floor_step: an optional raised or lowered floor patch.

    Returns:
        The XML string (load with ``mujoco.MjModel.from_xml_string``).
    """
    params = RobotParams() if params is None else params
    contact = ContactSettings() if contact is None else contact
    mu = float(params.friction if friction is None else friction)
    if not mu > 0:
        raise ValueError(f"`friction` must be > 0, got {mu}")
    m, ell, s, inertia = (
        np.asarray(v, dtype=float) for v in (params.mass, params.length, params.com, params.inertia)
    )
    limit = float(params.torque_limit)
    motors = "".join(
        f'<motor name="{j}_motor" joint="{j}" gear="1" ctrllimited="true" ctrlrange="{_f([-limit, limit])}"/>'
        for j in JOINTS[3:]
    )
    noslip = f' noslip_iterations="{int(contact.noslip_iterations)}"' if contact.noslip_iterations else ""
    return (
        '<mujoco model="semiquad">'
        '<compiler angle="radian" inertiafromgeom="false" autolimits="true"/>'
        f'<option timestep="{_f(contact.timestep)}" gravity="0 0 {_f(-float(params.gravity))}" '
        f'cone="{contact.cone}" impratio="{_f(contact.impratio)}" solver="{contact.solver}" '
        f'tolerance="{_f(contact.tolerance)}" iterations="{int(contact.iterations)}" '
        f'integrator="{contact.integrator}"{noslip}/>'
        '<visual><global offwidth="640" offheight="480"/>'
        '<headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/></visual>'
        '<asset><texture name="grid" type="2d" builtin="checker" width="64" height="64" '
        'rgb1="0.92 0.92 0.9" rgb2="0.78 0.78 0.76"/>'
        '<material name="grid" texture="grid" texrepeat="200 10"/></asset>'
        "<worldbody>"
        '<light pos="0 -2 3" dir="0 1 -1.5" diffuse="0.8 0.8 0.8"/>'
        + _floor(contact, floor_step)
        + '<body name="body" pos="0 0 0">'
        '<joint name="root_x" type="slide" axis="1 0 0"/>'
        '<joint name="root_z" type="slide" axis="0 0 1"/>'
        '<joint name="root_pitch" type="hinge" axis="0 -1 0"/>'
        + _link("body_geom", ell[2], ell[2] - s[2], m[2], inertia[2], "0.3 0.3 0.3 1")
        + '<site name="hind_hip_site" pos="0 0 0"/>'
        + f'<site name="front_hip_site" pos="{_f(ell[2])} 0 0"/>'
        + _leg("hind", params, 0.0, True, contact, mu)
        + _leg("front", params, ell[2], False, contact, mu)
        + "</body></worldbody>"
        f"<actuator>{motors}</actuator>"
        "</mujoco>"
    )


def build_model(params=None, contact=None, friction=None, floor_step=None):
    """``mujoco.MjModel`` of :func:`mjcf_xml` (same arguments)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(mjcf_xml(params, contact, friction, floor_step))
