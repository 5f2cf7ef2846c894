"""Ctrl-C that lands inside a compiled (numba) call.

numba's dispatcher then returns with the ``KeyboardInterrupt`` pending, and Python raises
``SystemError("CPUDispatcher(...) returned a result with an exception set")`` chained to
it: an ``Exception``, which the episode loops' catch-alls would count as a failed episode
(and a solver's as a solver fault), so the Ctrl-C was lost. :func:`interruptible` wraps
the public entry points (env ``reset``/``step``, the filters' calls) so that callers see
the ``KeyboardInterrupt`` itself; :func:`raise_if_interrupted` is the first line of every
catch-all that may run compiled code.
"""
from __future__ import annotations

import functools


def raise_if_interrupted(err: BaseException) -> None:
    """Raise the ``KeyboardInterrupt`` that ``err`` was caused by, if any (else return)."""
    seen = err
    while seen is not None:
        if isinstance(seen, KeyboardInterrupt):
            raise seen from None
        seen = seen.__cause__ or seen.__context__


def interruptible(method):
    """``method`` with a ``SystemError`` caused by Ctrl-C raised as the ``KeyboardInterrupt``."""
    @functools.wraps(method)
    def call(*args, **kwargs):
        try:
            return method(*args, **kwargs)
        except SystemError as err:
            raise_if_interrupted(err)
            raise
    return call
