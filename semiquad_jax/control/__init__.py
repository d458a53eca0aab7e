"""Orbital stabilisation of a nominal gait: transverse linearisation, Riccati/SDP gains, closed loop."""

from .controller import ControllerError, build_controller, load_controller, polish_periodic

__all__ = ["ControllerError", "build_controller", "load_controller", "polish_periodic"]
