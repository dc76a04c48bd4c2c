"""The ``mati`` command line: one module per verb.

- :mod:`~mati_monitor.cli.main`: the top-level parser and the verb table (``mati``,
  ``python -m mati_monitor.cli``),
- :mod:`~mati_monitor.cli._certify`, :mod:`~mati_monitor.cli._replay`,
  :mod:`~mati_monitor.cli._recover`, :mod:`~mati_monitor.cli._demo`: one verb each, with
  ``add_arguments(parser)`` and ``run(args) -> int``,
- :mod:`~mati_monitor.plots`: the ``--plot`` images and their path checks,
- :mod:`~mati_monitor.cli._progress`: the progress bar on stderr.

Only :mod:`~mati_monitor.cli.main` is imported here: a verb's module loads when the parser is
built, its heavy dependencies when it runs.
"""

from mati_monitor.cli.main import build_parser, main

__all__ = ['build_parser', 'main']
