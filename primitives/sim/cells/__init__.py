"""Packaged cell files (default.yaml = a copy of cells/sim.yaml, found by
``primitives.cell.default_cell_path()`` when the repository checkout is not there)."""
