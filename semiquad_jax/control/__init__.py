"""Orbital stabilisation of a nominal gait: transverse linearisation, Riccati/SDP gains, closed loop."""

from .cli import build_controller, load_controller, polish_periodic

__all__ = ["build_controller", "load_controller", "polish_periodic"]
