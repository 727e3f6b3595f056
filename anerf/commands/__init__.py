"""Subcommands of the ``anerf`` CLI; each module has ``add_arguments(parser)`` and ``run(args)``.

The scripts in ``tools/`` are thin wrappers around the same modules.
"""
