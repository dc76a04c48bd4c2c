"""The ``mati`` command line: one module per verb."""
