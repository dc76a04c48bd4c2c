"""The SOS back end for polynomial loops (the program of eq. ``eq_poly``).

- ``_program``: :class:`SosProgram`, the back end (:mod:`mati_monitor.certify._backend`);
- ``_basis``: monomials, Newton polytope basis, the program's structure;
- ``_exact``: the exact rational check of the Gram matrices;
- ``_grid``: the float grid check of the storage function's bounds.

Importing it loads cvxpy; :mod:`mati_monitor.certify` loads it on first use.
"""

from mati_monitor.certify.sos._program import (
    EPSILON_V,
    EXACT_LIMIT,
    GRAM_MARGIN,
    INFLATIONS,
    MAX_BASIS,
    MAX_VERTICES,
    SosProgram,
)

__all__ = ['SosProgram', 'GRAM_MARGIN', 'EPSILON_V', 'INFLATIONS', 'MAX_VERTICES', 'MAX_BASIS',
           'EXACT_LIMIT']
