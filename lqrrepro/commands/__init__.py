"""CLI commands, one module per command (or group): plain functions whose Typer annotations are the options.

``lqrrepro.cli`` imports them and registers them in its ``COMMANDS`` order; a module loads its heavy
libraries inside the command function, so importing it stays cheap.
"""
