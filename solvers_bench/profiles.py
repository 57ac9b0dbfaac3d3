"""Named solver-setting profiles, for the cvxpy path (each solver's own option names) and for the
native path (generic ``eps_abs``/``eps_rel``, mapped by each adapter).

PIQP's high profile also selects its dense backend through cvxpy (cvxpy's default is the sparse
one), the backend of the native adapter: PIQP's stopping test is relative to the objective's scale
(about 1e5 here, from the exact-penalty weight), so two backends stop 1e-2 mU/min apart and only
the same backend reproduces the same u.

``tuned``: the default profile plus what was found to matter for this QP: ProxQP starts its
proximal parameters at mu_in = mu_eq = 1e-4 instead of 1e-1 / 1e-3 (measured natively: 4 instead of
9 iterations, 71 instead of 144 us of solver time, same clinical outcome); the others as default.

``default``: each solver as it comes (through cvxpy: cvxpy's defaults for it; natively: the
solver's own defaults, except ProxQP, whose eps_abs is set to cvxpy's 1e-8 so both paths solve the
same problem). ``high``: eps 1e-9 on the absolute and relative tolerances (gap and feasibility).
"""

from __future__ import annotations

PROFILES = ("default", "high", "tuned")
EPS_HIGH = 1e-9

_CVXPY_HIGH: dict[str, tuple[tuple[str, object], ...]] = {
    "CLARABEL": (("tol_gap_abs", EPS_HIGH), ("tol_gap_rel", EPS_HIGH), ("tol_feas", EPS_HIGH)),
    "PIQP": (
        ("eps_abs", EPS_HIGH),
        ("eps_rel", EPS_HIGH),
        ("eps_duality_gap_abs", EPS_HIGH),
        ("eps_duality_gap_rel", EPS_HIGH),
        ("check_duality_gap", True),
        ("backend", "dense"),
    ),
    "PROXQP": (
        ("eps_abs", EPS_HIGH),
        ("eps_rel", 0.0),
        ("check_duality_gap", True),
        ("eps_duality_gap_abs", EPS_HIGH),
        ("eps_duality_gap_rel", EPS_HIGH),
    ),
    "OSQP": (("eps_abs", EPS_HIGH), ("eps_rel", EPS_HIGH), ("max_iter", 200_000), ("polish", True)),
    # primal only: DAQP's dual tolerance defaults to 1e-12, so 1e-9 would loosen it, and with the
    # proximal term cvxpy switches on for this QP (its penalty slack has no curvature) a looser
    # dual tolerance ended 6 of 288 steps with user_limit (the findings in the benchmark report)
    "DAQP": (("primal_tol", EPS_HIGH),),
}


TUNED_MU = 1e-4


def cvxpy_options(solver: str, profile: str) -> tuple[tuple[str, object], ...]:
    """Options passed to ``Problem.solve`` for ``solver`` under ``profile``."""
    if profile == "high":
        return _CVXPY_HIGH.get(solver, ())
    if profile == "tuned" and solver == "PROXQP":
        return (("mu_in", TUNED_MU), ("mu_eq", TUNED_MU))
    return ()


def same_as_default(solver: str, profile: str) -> bool:
    """Whether ``profile`` gives ``solver`` exactly the ``default`` settings on both paths: ``tuned``
    for every solver but ProxQP (its only change is ProxQP's proximal start; the native adapters of
    the others ignore ``mu_in`` / ``mu_eq``). The benchmark runs such a pair once."""
    return profile == "tuned" and solver != "PROXQP"


def native_settings(profile: str) -> tuple[tuple[str, float], ...]:
    """Settings passed to the native adapters under ``profile`` (adapters ignore keys not theirs)."""
    if profile == "high":
        return (("eps_abs", EPS_HIGH), ("eps_rel", EPS_HIGH))
    if profile == "tuned":
        return (("mu_in", TUNED_MU), ("mu_eq", TUNED_MU))
    return ()
