"""``python -m mati_monitor.cli``: the ``mati`` command."""

import sys

from mati_monitor.cli.main import main

sys.exit(main())
