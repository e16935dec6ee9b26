"""``aimm calibrate METHOD``: one module per calibration under ``aimm.cli.calibrate``.

Each module defines ``register(subparsers)``; they are discovered like the top-level commands.
"""

from __future__ import annotations

import importlib
import pkgutil


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="compute a calibration from images, scans or a dataset",
                       description="Calibrations: each method has its own --help.")
    methods = p.add_subparsers(dest="method", metavar="METHOD")
    from aimm.cli import calibrate

    for info in sorted(pkgutil.iter_modules(calibrate.__path__), key=lambda m: m.name):
        if not info.name.startswith("_"):
            importlib.import_module(f"aimm.cli.calibrate.{info.name}").register(methods)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
