"""The ``thor`` command line: ``thor demo``, ``build-library``, ``inspect``, ``recognize``,
``segment``, ``evaluate``, ``scenes`` and ``describe``.

Every command has ``--help`` with units.  Exit codes: 0 ok, 1 failure (bad input files, a
library or dataset that cannot be read: one line on stderr, no traceback), 2 usage (bad
or missing arguments).  ``-v`` / ``-vv`` turn on logging; ``--json`` prints
machine-readable output where a command has some.

Layout: :mod:`thor.cli.parser` (arguments), :mod:`thor.cli.commands` (one function per
command), :mod:`thor.cli._common` (checked input readers), :mod:`thor.cli.entry`
(:func:`main`: exit codes and one-line errors).
"""

from thor.cli.entry import main

__all__ = ["main"]
