"""Figures: matplotlib plots of responses and studies (no solving here)."""
