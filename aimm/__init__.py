"""AIMM: skill-based programming of autonomous industrial mobile manipulators.

Layers (imports go downward only):
    tasks            YAML task scripts and their runner
    skills           teachable/executable skills on a small base
    primitives       typed device interfaces, one folder per backend (sim, ur, robotiq, ...)
    vision_protocol  the TCP link to an external vision system
    aimm             pure core: geometry, calibration, file formats, taught-data store, CLI
``aimm.geometry`` and ``aimm.calibration`` import no devices.
"""

__version__ = "0.1.0"
