"""Evaluation: benchmark episodes, metrics, and pictures."""

from safefilter.eval.plots import UNKNOWN_COLOR, plot_top_view

__all__ = ["plot_top_view", "UNKNOWN_COLOR"]
