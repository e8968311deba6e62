"""CLI commands, one module per group; each imports ``app`` from ``lqrrepro.cli`` and adds to it.

Modules are imported in name order; ``lqrrepro --help`` lists commands in ``cli._COMMAND_ORDER``.
"""
