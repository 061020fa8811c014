"""CLI commands: one module per command (or per source for `convert`), registered by ``e2data.cli``.

Command modules import only typer/rich at import time; heavy dependencies load inside the command.
"""
