"""Experiments above the planners: the Table II benchmark (`benchmark`) and OMPL benchmark
logs (`ompl_log`)."""
