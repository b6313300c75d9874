"""Equinox runtime checks in NaN mode while tracing (no host callbacks in the compiled code)."""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def lenient_errors():
    """Trace with equinox runtime checks returning NaN instead of raising (``EQX_ON_ERROR=nan``).

    In forward mode, diffrax differentiates each implicit stage's Newton solve by the implicit
    function theorem; when a trial step's Newton iteration diverges (the step is then rejected and
    retried smaller), the tangent's linear solve sees NaN and lineax raises, killing the whole fit
    although the solve itself succeeds. With this mode the discarded tangent is NaN and never reaches
    the saved outputs. Applied only while our fit functions are traced (equinox reads the mode at
    trace time); elsewhere the user's setting is untouched.
    """
    try:
        import equinox._errors as ee
    except ImportError:  # pragma: no cover - layout of another equinox version
        yield
        return
    old = getattr(ee, "EQX_ON_ERROR", None)
    ee.EQX_ON_ERROR = "nan"
    try:
        yield
    finally:
        ee.EQX_ON_ERROR = old
