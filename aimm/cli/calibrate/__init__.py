"""Calibration subcommands of ``aimm calibrate`` (one module each, discovered)."""
