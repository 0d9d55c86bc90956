"""koopnav service: Koopman/EDMD forward models of a walking G1 and safe MPC navigation."""

__version__ = "0.1.0"
