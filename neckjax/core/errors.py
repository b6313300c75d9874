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

    Equinox reads the mode while tracing, but JAX's trace cache is not keyed on it: an inner jitted
    function (diffrax's solve, lineax's solves) traced inside a program in one mode would be
    handed, checks and all, to a program traced in the other. So the block also runs in a trace
    context of its own (:func:`_own_trace_context`). This separates the jaxprs of functions
    called inside a trace, not the compiled executable of a jitted function called at top level
    (JAX's dispatch cache is keyed otherwise): neckjax's own NaN-mode calls go through fresh
    programs (:mod:`neckjax.core.executables`).
    """
    try:
        import equinox._errors as ee
    except ImportError:  # pragma: no cover - layout of another equinox version
        yield
        return
    old = getattr(ee, "EQX_ON_ERROR", None)
    ee.EQX_ON_ERROR = "nan"
    try:
        with _own_trace_context():
            yield
    finally:
        ee.EQX_ON_ERROR = old


def equinox_mode() -> str:
    """Equinox's error mode as it stands ("raise", "nan", ...; "?" where equinox hides it)."""
    try:
        import equinox._errors as ee
    except ImportError:  # pragma: no cover - layout of another equinox version
        return "?"
    return str(getattr(ee, "EQX_ON_ERROR", "?"))


#: a regular expression that matches nothing (an empty negative lookahead), named for the mode
_NAN_MODE = "(?!)neckjax-equinox-checks-as-nan"


def _own_trace_context():
    """A JAX trace context apart from the default one, changing nothing that is computed.

    JAX keys the jaxprs it caches for jitted functions called inside a trace on the options it
    marks as part of the trace context; of those,
    ``jax_hlo_source_file_canonicalization_regex`` only edits the source-file names in the HLO
    metadata. Adding an alternative that never matches leaves every name (and the user's own
    pattern, if any) as it was while giving the NaN-mode traces cache entries of their own.
    Where this JAX lacks the option, nothing is changed (``neckjax.core.executables`` still
    traces afresh a NaN-mode program that holds host callbacks)."""
    try:
        from jax._src import config as jc

        state = jc.hlo_source_file_canonicalization_regex
        user = state.value
    except (ImportError, AttributeError):  # pragma: no cover - another jax layout
        return contextlib.nullcontext()
    if user and _NAN_MODE in user:  # nested: already apart
        return contextlib.nullcontext()
    return state(_NAN_MODE if not user else f"(?:{user})|{_NAN_MODE}")
