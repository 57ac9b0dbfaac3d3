"""GP-MPC study suite: reproduction of Ortmann et al. (ACC 2019) and a closed-loop QP solver benchmark."""

__version__ = "0.1.0"
