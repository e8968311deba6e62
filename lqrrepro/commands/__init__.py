"""CLI commands, one module per group; each imports ``app`` from ``lqrrepro.cli`` and adds to it.

Modules are imported in name order, which is also the order of ``lqrrepro --help``.
"""
