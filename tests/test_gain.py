"""The plant-measured patient figures against independent computations: the insulin gain against
the steady state of the Dalla Man equations solved with scipy.optimize.fsolve (written out here
from the model's equations, not the plant's code), and the bolus drop per unit against
scipy.integrate.solve_ivp (adaptive Runge-Kutta, tight tolerances) on the plant's right-hand side
instead of the plant's fixed-step RK4."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from study.patient.gain import STEP_MU_PER_MIN, bolus_drop_per_unit, insulin_gain
from study.patient.patients import PatientParams, load_patient
from study.patient.plant import make_rhs

PATIENTS = ["adult#001", "adolescent#003", "child#001"]


def fasting_bg(p: PatientParams, insulin_u_per_min: float) -> float:
    """Steady-state plasma glucose (mg/dl) with no meal and constant insulin, k_IS = 1.

    Insulin (linear): Isc1 = u / (ka1 + kd), Isc2 = kd Isc1 / ka2, and Ip, Il from
    0 = -(m2 + m4) Ip + m1 Il + ka1 Isc1 + ka2 Isc2, 0 = -(m1 + m30) Il + m2 Ip; then
    X = Ip / Vi - Ib and Id = Ip / Vi. Glucose: Gp, Gt from
    0 = EGP - Fsnc - E(Gp) - k1 Gp + k2 Gt and 0 = -(Vm0 + Vmx X) Gt / (Km0 + Gt) + k1 Gp - k2 Gt,
    EGP = kp1 - kp2 Gp - kp3 Id, E = ke1 (Gp - ke2) above ke2.
    """
    u = insulin_u_per_min * 6000.0 / p.BW  # pmol/(kg min)
    isc1 = u / (p.ka1 + p.kd)
    isc2 = p.kd * isc1 / p.ka2
    a = np.array([[-(p.m2 + p.m4), p.m1], [p.m2, -(p.m1 + p.m30)]])
    ip, _ = np.linalg.solve(a, [-(p.ka1 * isc1 + p.ka2 * isc2), 0.0])
    x, idd = ip / p.Vi - p.Ib, ip / p.Vi

    def residual(z: np.ndarray) -> list[float]:
        gp, gt = z
        egp = max(p.kp1 - p.kp2 * gp - p.kp3 * idd, 0.0)
        renal = p.ke1 * (gp - p.ke2) if gp > p.ke2 else 0.0
        return [
            egp - p.Fsnc - renal - p.k1 * gp + p.k2 * gt,
            -(p.Vm0 + p.Vmx * x) * gt / (p.Km0 + gt) + p.k1 * gp - p.k2 * gt,
        ]

    z, _, ok, msg = fsolve(residual, [p.x0[3], p.x0[4]], full_output=True, xtol=1e-12)
    assert ok == 1, msg
    return float(z[0] / p.Vg)


@pytest.mark.parametrize("name", PATIENTS)
def test_insulin_gain_equals_the_steady_state_of_the_equations(name: str) -> None:
    p = load_patient(name)
    assert fasting_bg(p, p.basal_u_per_min) == pytest.approx(p.Gb, abs=0.05)  # the table's basal state
    step = STEP_MU_PER_MIN / 1000.0
    expected = (fasting_bg(p, p.basal_u_per_min + step) - fasting_bg(p, p.basal_u_per_min)) / STEP_MU_PER_MIN
    # 4 days settle the step to far below 1e-6 of the gain (the slowest mode is hours)
    assert insulin_gain(load_patient(name)) == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("name", PATIENTS)
def test_bolus_drop_per_unit_equals_an_adaptive_integration(name: str) -> None:
    p = load_patient(name)
    rhs = make_rhs(p)
    scale = 6000.0 / p.BW
    basal = p.basal_u_per_min * scale

    def f(u: float):  # type: ignore[no-untyped-def]
        return lambda _t, x: rhs(x, 0.0, u, 0.0, 1.0)

    first = solve_ivp(f(basal + 1.0 * scale), (0.0, 1.0), list(p.x0), method="DOP853", rtol=1e-10, atol=1e-10)
    rest = solve_ivp(f(basal), (1.0, 600.0), first.y[:, -1], method="DOP853", rtol=1e-10, atol=1e-10,
                     t_eval=np.arange(1.0, 601.0))  # fmt: skip
    lowest = min(p.Gb, float(rest.y[3].min() / p.Vg))
    assert bolus_drop_per_unit(load_patient(name)) == pytest.approx(p.Gb - lowest, rel=1e-3, abs=0.01)


@pytest.mark.parametrize("name", ["adult#001", "child#001"])
def test_a_unit_lowers_glucose_more_when_glucose_is_high(name: str) -> None:
    """The plant's utilisation rises with tissue glucose: 1 U from a steady 250 mg/dl drops glucose
    more than from basal; the guard's default rule is the largest of the plant's two drops and the
    rule of 1800."""
    from study.patient.gain import RULE_OF_1800, bolus_drop_per_unit_high, guard_drop_per_unit

    high, basal = bolus_drop_per_unit_high(load_patient(name)), bolus_drop_per_unit(load_patient(name))
    assert high > 1.2 * basal
    rule = RULE_OF_1800 / load_patient(name).TDI
    assert guard_drop_per_unit(load_patient(name)) == max(high, rule) >= max(basal, rule)
    assert guard_drop_per_unit(load_patient(name), "measured") == basal
    with pytest.raises(ValueError, match="rule must be"):
        guard_drop_per_unit(load_patient(name), "table")


@pytest.mark.parametrize("name", ["adolescent#003", "adult#009", "child#001"])
def test_the_stored_drops_are_the_measured_ones(name: str) -> None:
    """The table `make gains` writes is what the plant measures now. Tolerance 1e-12 relative: on
    the machine that wrote the table the two are equal to the last bit; the plant is plain Python
    floats, so another x86-64 machine differs only where its libm rounds tanh in the last bit,
    and 1e-12 leaves room for that while any change of the plant or of the procedure fails."""
    from study.patient.gain import (
        bolus_drop_per_unit_high,
        measure_bolus_drop_per_unit,
        measure_bolus_drop_per_unit_high,
    )

    p = load_patient(name)
    assert bolus_drop_per_unit(p) == pytest.approx(measure_bolus_drop_per_unit(p), rel=1e-12)
    assert bolus_drop_per_unit_high(p) == pytest.approx(measure_bolus_drop_per_unit_high(p), rel=1e-12)


def test_a_patient_changed_from_the_table_is_measured_not_read() -> None:
    from study.patient.gain import measure_bolus_drop_per_unit

    p = load_patient("adult#001")
    changed = p.replace(Vmx=p.Vmx * 1.5)
    assert changed.name == p.name
    assert bolus_drop_per_unit(changed) == measure_bolus_drop_per_unit(changed) != bolus_drop_per_unit(p)
