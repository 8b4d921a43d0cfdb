"""The ``thor`` command line: ``thor demo``, ``build-library``, ``inspect``, ``recognize``,
``segment``, ``evaluate``, ``scenes`` and ``describe``.

Every command has ``--help`` with units.  Exit codes: 0 ok, 1 failure (bad input files, a
library or dataset that cannot be read: one line on stderr, no traceback), 2 usage (bad
or missing arguments).  ``-v`` / ``-vv`` turn on logging; ``--json`` prints
machine-readable output where a command has some.

Layout: one module per command (``library``: build-library, inspect, calibrate), each with
its ``cmd_<name>`` and the ``register`` adding its subparser; :mod:`thor.cli.options` (types,
shared option groups), :mod:`thor.cli.parser` (top level), :mod:`thor.cli.common` (checked
readers), :mod:`thor.cli.entry` (:func:`main`: exit codes and one-line errors).  Commands
import the pipeline when they run, so ``thor --help`` stays cheap (docs/decisions.md).
"""

from thor.cli.entry import main

__all__ = ["main"]
