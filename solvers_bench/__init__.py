"""Benchmarks: the open-loop plant, the closed loop, and QP solvers inside the closed loop."""
