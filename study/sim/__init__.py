"""Simulation: scenarios, fault injection, the open and closed loops, metrics and run folders."""
