"""Matplotlib figures (Agg backend, files only): tubes, plans with Monte Carlo runs, training
curves. `plot_tubes` draws the closed-loop tube figure of `sensiplan tubes --plot`."""

from sensiplan.plots.tubes import plot_tubes

__all__ = ["plot_tubes"]
