"""Tasks: skills composed into YAML task scripts (``schema``), checked by ``loader`` with
FILE:LINE:COL errors before anything moves, and run by ``runner`` (JSONL log in ``runlog``)."""
