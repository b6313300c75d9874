"""Injury criteria, curve ratings (ISO/TS 18571) and peak values of a response."""
