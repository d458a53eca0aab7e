"""One MuJoCo walk of a gait under one of the toolkit's laws, from a gait and a controller file.

:func:`prepare` builds the nominal reduced solution and the torque law exactly as ``semiquad
closedloop`` does (the controller's polished θ̇0, its impact mode, its gains); :func:`mujoco_walk`
walks it in MuJoCo (:func:`.walk.walk`) and :func:`report_text` prints the per-step report.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .. import full
from ..control.controller import GAIN_LAWS, LAWS, resolve_law_name
from ..hybrid import SimConfig, simulate_reduced
from ..params import RobotParams
from .mjcf import ContactSettings
from .walk import WalkResult, WalkSettings, walk

__all__ = ["LAWS", "prepare", "PreparedWalk", "prepare_walk", "walk_prepared", "mujoco_walk", "report_text"]

SUPPORT = ("pd", "same")


def prepare(
    gait, law_name: str, controller=None, impact: str = "rigid", params: RobotParams | None = None,
    contact_aware: bool | None = None,
):  # fmt: skip
    """(nominal reduced solution, torque law) for `law_name` ∈ LAWS.

    Arguments:
        gait: the gait.
        law_name: "open" (nominal torques), "pd" (constraint PD), or a gain of the controller
            ("sdp", "reference", "lqr", "constant").
        controller: (data, transverse model, gains) of ``control.controller.load_controller``; needed for
            the gain laws; when given, its θ̇0 and impact mode are used.
        impact: the nominal cycle's impact mode without a controller ("rigid" or "thesis").
        contact_aware: False for the plain linear feedback where the controller records stance
            limits (control.controller.make_law).

    Raises:
        ValueError: an unknown law, a gain law without a controller or gain, or a gait whose
            nominal cycle fails or does not match the controller.
    """
    from ..control.controller import make_law

    params = RobotParams() if params is None else params
    law_name = resolve_law_name(law_name, controller[0] if controller is not None else None)
    if law_name not in LAWS:
        raise ValueError(f"`law` must be one of {', '.join(LAWS)}, got {law_name!r}")
    if controller is not None:
        data, tm, gains = controller
        impact = data["impact"]
        gait = dataclasses.replace(gait, thetadot0=jnp.asarray(float(data["thetadot0"])))
    sol = simulate_reduced(gait, params, SimConfig.for_impact(impact, grid=0))
    if int(sol.status) != 0:
        raise ValueError(f"gait {gait.name!r}: the nominal reduced cycle fails (status {int(sol.status)})")
    if law_name == "open":
        return sol, full.NominalTorque()
    if law_name == "pd":
        return sol, full.ConstraintPD()
    if controller is None:
        raise ValueError(f"law {law_name!r} needs a controller (semiquad control GAIT --out CTRL)")
    if not np.allclose(np.asarray(sol.phases.duration), np.asarray(tm.duration), rtol=1e-6, atol=1e-9):
        raise ValueError("the gait does not match the controller (phase durations differ)")
    return sol, make_law(law_name, tm, gains, data, contact_aware)


@dataclasses.dataclass
class PreparedWalk:
    """Everything a walk of one gait under one law needs but its initial errors and floor
    (:func:`prepare_walk`); one preparation serves many walks (:func:`.batch.walk_batch`)."""

    gait_id: str
    law_name: str
    sol: object
    law: object
    support_law: object
    impact: str
    params: RobotParams
    contact: ContactSettings
    settings: WalkSettings
    mu: float | None


def prepare_walk(
    gait,
    law_name: str = "default",
    controller=None,
    impact: str = "rigid",
    mu: float | None = None,
    settings: WalkSettings | None = None,
    contact: ContactSettings | None = None,
    params: RobotParams | None = None,
    support: str = "same",
    contact_aware: bool | None = None,
) -> PreparedWalk:
    """The nominal cycle and the laws of :func:`mujoco_walk` (its arguments; raises its errors);
    `law_name` "default" is the controller's default law."""
    params = RobotParams() if params is None else params
    if mu is not None and not (np.isfinite(mu) and mu > 0):
        raise ValueError(f"`mu` must be > 0, got {mu}")
    if support not in SUPPORT:
        raise ValueError(f"`support` must be one of {', '.join(SUPPORT)}, got {support!r}")
    law_name = resolve_law_name(law_name, controller[0] if controller is not None else None)
    sol, law = prepare(gait, law_name, controller, impact, params, contact_aware)
    support_law = full.ConstraintPD() if law_name in GAIN_LAWS and support == "pd" else None
    return PreparedWalk(
        gait_id=gait.name,
        law_name=law_name,
        sol=sol,
        law=law,
        support_law=support_law,
        impact=controller[0]["impact"] if controller is not None else impact,
        params=params,
        contact=ContactSettings() if contact is None else contact,
        settings=WalkSettings() if settings is None else settings,
        mu=mu,
    )


def walk_prepared(prep: PreparedWalk, errors: dict | None = None, floor: float | None = None, x0=None):
    """(result, summary) of one walk of `prep` from the nominal start plus `errors` ({name: value},
    names of full.ERROR_NAMES: the nominal post-impact state of phase 1 with those coordinates
    moved, nothing else; :func:`semiquad_jax.full.perturb_state`, as ``semiquad closedloop``) on a
    floor patch of height `floor` [m] under the first front-foot landing; or from the toolkit
    state `x0` (10,) at the start of phase 1 where given (then `errors` must be empty)."""
    if floor is not None and not (np.isfinite(floor) and abs(floor) < 0.1):
        raise ValueError(f"`floor` must be a height below 0.1 m in magnitude, got {floor}")
    if x0 is None:
        x0 = full.perturb_state(full.nominal_start(prep.sol), errors or {})
    elif errors:
        raise ValueError("`errors` and `x0` exclude each other: give the start state or its errors")
    result = walk(
        prep.sol,
        prep.law,
        prep.params,
        prep.contact,
        prep.settings,
        np.asarray(x0),
        prep.mu,
        floor,
        prep.support_law,
    )
    summary = {
        "id": prep.gait_id,
        "law": prep.law_name,
        "support_law": "pd" if prep.support_law is not None else prep.law_name,
        "contact_aware": bool(getattr(prep.law, "stance_limits", None)),
        "impact": prep.impact,
        "errors": errors or {},
        "floor": floor,
        "mu": float(prep.params.friction if prep.mu is None else prep.mu),
        "steps_requested": prep.settings.steps,
        "control_period_s": prep.settings.control_period * prep.contact.timestep,
        "law_switch": prep.settings.law_switch,
        "timestep_s": prep.contact.timestep,
        **result.summary(),
    }
    return result, summary


def mujoco_walk(
    gait,
    law_name: str = "default",
    controller=None,
    impact: str = "rigid",
    errors: dict | None = None,
    floor: float | None = None,
    mu: float | None = None,
    settings: WalkSettings | None = None,
    contact: ContactSettings | None = None,
    params: RobotParams | None = None,
    support: str = "same",
    contact_aware: bool | None = None,
) -> tuple[WalkResult, dict]:
    """Walk `gait` in MuJoCo under law `law_name` (see :func:`prepare`) from the nominal start plus
    `errors` ({name: value}, names of full.ERROR_NAMES); `floor`: a floor patch of that height [m]
    under the first front-foot landing; `mu`: the feet's friction; `support`: the law of a gain
    law outside single support, "same" (the gain law throughout, default) or "pd" (the constraint
    PD; :func:`.walk.walk`'s `support_law`: with the contact settings of docs/model.md §13 the SDP
    law needed it, with the current defaults it walks without).  Returns (result, its summary with
    the run's settings)."""
    prep = prepare_walk(
        gait, law_name, controller, impact, mu, settings, contact, params, support, contact_aware
    )
    return walk_prepared(prep, errors, floor)


def _fmt(v, spec, scale=1.0):
    return "—" if v is None else format(scale * v, spec)


def report_text(s: dict) -> str:
    """The per-step report of a :func:`mujoco_walk` summary as text."""
    lines = [
        f"gait {s['id']} in MuJoCo, law {s['law']}"
        + (f" ({s['support_law']} outside single support)" if s["support_law"] != s["law"] else "")
        + f" ({s['impact']} nominal), μ = {s['mu']:g}"
        + (f", floor patch {s['floor']:+g} m" if s["floor"] else "")
        + (f", errors {s['errors']}" if s["errors"] else ""),
        f"  {'walked' if s['survived'] else 'FAILED'}: {s['steps_walked']}/{s['steps_requested']} steps"
        + ("" if s["failure"] is None else f" — {s['failure']}"),
        f"  nominal: period {s['nominal_period']:.4f} s, step {1000 * s['nominal_step_length']:.1f} mm, "
        f"speed {s['nominal_speed']:.4f} m/s",
        "  step  period[s]  length[mm]  slip[mm] (h/f)     max|Ft|/Fn  min Fn[N]  peak|τ|  "
        "trailing foot after front/hind impact  ‖x−x*‖ at impacts",
    ]
    for st in s["steps"]:
        slip = (
            " ".join(f"{leg[0]} {v:.2f}" for leg, v in zip(st["stance_legs"], st["slip_mm"], strict=True))
            or "—"
        )
        trail = ", ".join(
            ("lifts after " + f"{1000 * imp['double_support_s']:.1f} ms")
            if imp["trailing_lift_off"]
            else "stays down"
            for imp in st["impacts"]
        )
        err = ", ".join(f"{imp['state_error']:.3f}" for imp in st["impacts"])
        lines.append(
            f"  {st['step']:>4}  {st['period']:.4f}     {1000 * st['step_length']:6.2f}      {slip:<16}"
            f"  {_fmt(st['max_friction_ratio'], '.3f'):>9}  {_fmt(st['min_normal_force'], '7.1f')}  "
            f"{st['peak_torque']:6.2f}   {trail:<38} {err}"
        )
    late = s["impacts"][2 * len(s["steps"]) :] if len(s["impacts"]) > 2 * len(s["steps"]) else []
    for imp in late:
        trail = "lifts" if imp["trailing_lift_off"] else "stays down"
        lines.append(
            f"  then: {imp['foot']} foot landed at t = {imp['t']:.4f} s, ‖x−x*‖ {imp['state_error']:.3f}, "
            f"trailing foot {trail}"
        )
    lines.append(
        f"  mean speed {_fmt(s['mean_speed'], '.4f')} m/s ({_fmt(s['speed_error'], '+.2%')} of nominal), worst "
        f"step-length error {_fmt(s['step_length_error_mm'], '.2f')} mm, worst slip {_fmt(s['max_slip_mm'], '.2f')} mm, "
        f"max friction ratio {_fmt(s['max_friction_ratio'], '.3f')}, min normal force {_fmt(s['min_normal_force'], '.1f')} N, "
        f"peak |τ| {_fmt(s['peak_torque'], '.2f')} N m"
    )
    lines.append(
        f"  {s['sim_time_s']:.2f} s simulated in {s['wall_time_s']:.1f} s wall "
        f"({s['wall_time_per_step_s']:.2f} s per step; control period {1000 * s['control_period_s']:g} ms, "
        f"dt {1000 * s['timestep_s']:g} ms)"
    )
    return "\n".join(lines)
