"""Sub-commands ``semiquad mjcf`` and ``semiquad mujoco`` (registered by semiquad_jax.cli).

``mjcf --out FILE.xml``: write the MJCF model of the robot (Table 1 parameters, the contact
settings of :class:`~semiquad_jax.engine.mjcf.ContactSettings`) for users of other tools.

``mujoco GAIT.json [--controller CTRL] --law LAW``: walk the gait in MuJoCo under one of the
toolkit's torque laws and print the per-step report (or ``--json``); ``--video`` renders it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["register", "cmd_mjcf", "cmd_mujoco"]


def _cli_error():
    from ..cli import CliError

    return CliError


def cmd_mjcf(args) -> int:
    from ..params import RobotParams
    from .mjcf import mjcf_xml

    try:
        text = mjcf_xml(RobotParams(), friction=args.mu)
    except ValueError as err:
        raise _cli_error()(str(err)) from None
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}")
    return 0


def _walk_settings(args):
    """(WalkSettings, ContactSettings) of the mujoco command's flags (raises their ValueError)."""
    from .mjcf import ContactSettings
    from .walk import WalkSettings

    settings = WalkSettings(steps=args.steps, control_period=args.control_period, law_switch=args.law_switch)
    return settings, ContactSettings() if args.timestep is None else ContactSettings(timestep=args.timestep)


def cmd_mujoco(args) -> int:
    from ..cli import _load
    from ..control.cli import load_controller, parse_errors
    from .run import mujoco_walk, report_text

    if args.video:  # MuJoCo picks its OpenGL backend at import: headless EGL unless told otherwise
        os.environ.setdefault("MUJOCO_GL", "egl")
    errors = parse_errors(args.error)
    if args.library is not None:
        return _mujoco_library(args, errors)
    for flag, value in (("--start", args.start), ("--lookahead-cycles", args.lookahead_cycles)):
        if value is not None:
            raise _cli_error()(f"{flag} needs --library LIB")
    if args.file is None:
        raise _cli_error()("GAIT is required (or --library LIB)")
    controller = load_controller(args.controller) if args.controller else None
    gait_id = args.id if args.id is not None else (controller[0]["id"] if controller else None)
    gait = _load(args.file, gait_id)
    try:
        settings, contact = _walk_settings(args)
        result, summary = mujoco_walk(
            gait,
            args.law,
            controller,
            args.impact,
            errors,
            args.floor,
            args.mu,
            settings,
            contact,
            support=args.support,
            contact_aware=not args.no_contact_aware,
        )
    except ValueError as err:
        raise _cli_error()(str(err)) from None
    if args.video:
        from .video import save_video

        summary["video"] = {
            "path": args.video,
            "renderer": save_video(result.mj_model, result.trace, args.video),
        }
    if args.json:
        print(json.dumps(summary))
    else:
        print(report_text(summary))
        if args.video:
            print(f"  video: {args.video} ({summary['video']['renderer']} renderer)")
    return 0


def _mujoco_library(args, errors) -> int:
    """`semiquad mujoco --library LIB`: the look-ahead's gait walked (library/walk.py)."""
    from ..library.cli import reject_single_gait_flags
    from ..library.store import LibraryError
    from ..library.walk import mujoco_library_walk
    from .run import report_text

    reject_single_gait_flags(args)
    if args.video:
        raise _cli_error()(
            "--video: not available with --library (walk the chosen gait with `semiquad mujoco GAIT`)"
        )
    if args.impact != "rigid":
        raise _cli_error()("--impact: with --library each gait's controller gives its impact mode")
    try:
        _, summary = mujoco_library_walk(
            args.library, args.start, errors, args.floor, args.law, *_walk_settings(args), args.mu,
            args.support, not args.no_contact_aware,
            3 if args.lookahead_cycles is None else args.lookahead_cycles,
        )  # fmt: skip
    except (LibraryError, ValueError) as err:
        raise _cli_error()(str(err)) from None
    if args.json:
        print(json.dumps(summary))
        return 0
    lib = summary["library"]
    print(
        f"library {lib['library']} ({lib['library_size']} gaits): start {lib['start']}, "
        f"look-ahead of {lib['horizon']} cycles chose {lib['gait']} ({lib['reason']})"
    )
    print(report_text(summary))
    return 0


def register(sub) -> None:
    from ..cli import GAIT_FILE_HELP
    from .run import SUPPORT
    from .walk import LAW_SWITCHES

    p = sub.add_parser("mjcf", help="write the robot's MJCF model for MuJoCo")
    p.add_argument("--out", required=True, help="output file (.xml)")
    p.add_argument("--mu", type=float, default=None, help="foot friction (default the robot's 0.7)")
    p.set_defaults(func=cmd_mjcf)

    p = sub.add_parser("mujoco", help="walk a gait in MuJoCo under one of the toolkit's torque laws")
    p.add_argument("file", nargs="?", default=None, help=GAIT_FILE_HELP + " (not with --library)")
    p.add_argument(
        "--library",
        default=None,
        metavar="LIB",
        help="walk the gait of library LIB that a look-ahead in the full model chooses from the start "
        "state (docs/library.md): --start's nominal start plus the --error values",
    )
    p.add_argument("--start", default=None, metavar="ID", help="with --library: the gait the errors perturb")
    p.add_argument(
        "--lookahead-cycles",
        type=int,
        default=None,
        metavar="N",
        help="with --library: cycles of each gait's look-ahead (default 3)",
    )
    p.add_argument(
        "--controller",
        default=None,
        help="controller directory from `semiquad control` (needed for gain laws)",
    )
    p.add_argument("--id", default=None, help="gait id (default: the controller's, else the first)")
    from ..control.cli import add_law_flags

    add_law_flags(p)
    p.add_argument(
        "--support",
        choices=SUPPORT,
        default="same",
        help="law of a gain law outside single support (stance foot off the floor or both feet "
        "on it): the same law (default) or the constraint PD",
    )
    p.add_argument(
        "--impact",
        choices=("rigid", "thesis"),
        default="rigid",
        help="impact mode of the nominal cycle without a controller (with one: the controller's)",
    )
    p.add_argument("--steps", type=int, default=20, help="gait cycles to walk (default 20)")
    p.add_argument(
        "--error",
        action="append",
        metavar="NAME=VALUE",
        help="initial-state error, NAME in theta, q2..q5, thetadot, dq2..dq5 (repeatable)",
    )
    p.add_argument(
        "--floor",
        type=float,
        default=None,
        metavar="DH",
        help="floor patch of height DH [m] at the first landing",
    )
    p.add_argument("--mu", type=float, default=None, help="foot friction μ (default the robot's 0.7)")
    p.add_argument(
        "--control-period",
        type=int,
        default=5,
        help="physics steps per law evaluation (zero-order hold, default 5)",
    )
    p.add_argument(
        "--law-switch",
        choices=LAW_SWITCHES,
        default="contact",
        help="the law passes to the next phase at the swing foot's first contact (default) or "
        "after the debounced confirmation",
    )
    p.add_argument("--timestep", type=float, default=None, help="MuJoCo time step [s] (default 5e-5)")
    p.add_argument("--video", default=None, metavar="FILE", help="render the walk (.gif or .mp4)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_mujoco)
