"""Orbital stabilisation of a nominal gait: transverse linearisation, Riccati/SDP gains, closed loop."""
