"""Analysis of rigs and fits: metrics, plots, reports."""
