"""Experiments built on the loop: the paper study's configurations, sweeps and the fault campaign."""
