"""Errors of the physics: an input outside the domain of a model, the solver or a fit.

Every error raised on purpose by :mod:`closures` is a :class:`ClosureError` (a ``ValueError``) with a
one-line message naming the offending parameter, so a caller can tell a bad input from a bug.  The
command line prints these messages without a traceback (``pipeline.errors.USER_ERRORS``).
"""
from __future__ import annotations

__all__ = ["ClosureError", "SolverError", "CataractingError", "FitError"]


class ClosureError(ValueError):
    """A model, solver or fit input outside its domain; the message is one line.

    Examples
    --------
    >>> from closures import Bonamy, ClosureError
    >>> try:
    ...     Bonamy(mu=-1.0)
    ... except ClosureError as exc:
    ...     print(exc)
    closure.mu = -1.0 is out of range (must be >= 0)
    """


class SolverError(ClosureError):
    """The unsteady solver cannot go on: a state that is not finite, or no more steps allowed.

    Examples
    --------
    >>> from closures import ClosureError, SolverError
    >>> issubclass(SolverError, ClosureError)
    True
    """


class CataractingError(ClosureError):
    """The steady drum has no solution of the slope law: the flow would leave the bed (cataract),
    or the model cannot feed the layer at the top of the interface.

    Examples
    --------
    >>> from closures import CataractingError, ClosureError
    >>> issubclass(CataractingError, ClosureError)
    True
    """


class FitError(ClosureError):
    """Too few usable points (or a degenerate profile) for a closure fit.

    Examples
    --------
    >>> from closures import ClosureError, FitError
    >>> issubclass(FitError, ClosureError)
    True
    """
