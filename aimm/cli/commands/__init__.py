"""One module per command group; each defines ``register(subparsers)`` (see ``aimm.cli``)."""
