"""Errors raised for bad input. ``InputError`` is a ``ValueError`` whose message names the problem."""


class InputError(ValueError):
    """Bad input: a bad file, a shape, a non-positive-definite covariance, an infeasible start, ..."""


class SolverError(RuntimeError):
    """A numerical method failed (the message says which and why)."""
