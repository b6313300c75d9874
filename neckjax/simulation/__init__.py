"""One simulation: T1 pulses and built-in cases, :func:`simulate` and its :class:`Response`,
and the run records stored with results."""
