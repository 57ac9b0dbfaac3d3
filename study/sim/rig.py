"""The rig: a patient's plant with its CGM and insulin pump, built in one place.

The closed loop (:mod:`study.sim.loop`), the open loop (:mod:`study.sim.open_loop`, and through it
the gymnasium environment) and the identification experiments (:mod:`study.identification`) all
build their devices here, from the suite's devices by name, from a data row, or from a user's
object that follows the protocols below (simglucose's ``T1DPatient``, ``CGMSensor`` and
``InsulinPump``, composed the same way).

What the loops call of a device, and nothing else:

* a sensor: ``read(minute, sensor_glucose_mg_dl) -> reading_mg_dl`` every minute (:class:`Sensor`),
  built per run by a :class:`SensorFactory` ``factory(minutes, seed)``, where ``seed`` is the
  run's CGM noise seed (None for a noise-free run). A class whose constructor takes
  ``(minutes, seed)`` is such a factory; so is :class:`study.devices.sensor.CGM` with its
  parameters bound;
* a pump: ``deliver(basal_u_per_min, bolus_u) -> u_per_min`` every minute (:class:`InsulinPump`);
  the object is used as it is by every run of a configuration, so it should keep no state
  between calls (the suite's :class:`~study.devices.pump.Pump` keeps none).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from study.common.errors import InputError
from study.devices.pump import Pump, PumpLimits, load_pump
from study.devices.sensor import CGM, SensorParams, load_sensor
from study.patient.patients import Patient
from study.patient.plant import Plant, PlantConfig


@runtime_checkable
class Sensor(Protocol):
    """A CGM as the loops use it: one call a minute, the reading it shows then."""

    def read(self, minute: int, sensor_glucose: float) -> float:
        """The reading (mg/dl) at ``minute`` (minutes since the run's start).

        Parameters
        ----------
        minute : int
            The minute of the run.
        sensor_glucose : float
            The plant's subcutaneous glucose (``Gs / Vg``, mg/dl) at that minute.

        Returns
        -------
        float
            What the sensor shows (mg/dl); a sensor that samples every few minutes holds its last
            reading between samples.
        """
        ...


#: Builds a run's sensor: ``factory(minutes, seed)``, ``seed`` the run's CGM seed or None.
SensorFactory = Callable[[int, "int | None"], Sensor]


@runtime_checkable
class InsulinPump(Protocol):
    """A pump as the loops use it: one call a minute, the insulin it delivers over that minute."""

    def deliver(self, basal_u_per_min: float, bolus_u: float = 0.0) -> float:
        """Insulin delivered over this minute (U/min), basal rate and bolus within its limits.

        Parameters
        ----------
        basal_u_per_min : float
            The basal rate asked for (U/min).
        bolus_u : float
            The bolus asked for now (U).

        Returns
        -------
        float
            The insulin delivered over the minute (U/min).
        """
        ...


#: How a sensor may be given: a name of ``data/sensor_params.csv``, a parameter row, or a factory.
SensorSpec = str | SensorParams | SensorFactory
#: How a pump may be given: a name of ``data/pumps.csv``, its limits, or a pump object.
PumpSpec = str | PumpLimits | InsulinPump


@dataclass
class Rig:
    """What a run steps: the patient's ``plant``, its ``cgm`` and its ``pump``."""

    plant: Plant
    cgm: Sensor
    pump: InsulinPump


def check_devices(sensor: object, pump: object) -> None:
    """Raise :class:`InputError` (field ``sensor`` or ``pump``) unless both are of a kind
    :func:`build_rig` takes."""
    if not (isinstance(sensor, str | SensorParams) or callable(sensor)):
        raise InputError("sensor", f"{sensor!r}: a sensor name, SensorParams or a factory(minutes, seed)")
    if not isinstance(pump, str | PumpLimits | InsulinPump):
        raise InputError("pump", f"{pump!r}: a pump name, PumpLimits or an object with deliver()")


def build_sensor(sensor: SensorSpec, minutes: int, seed: int | None) -> Sensor:
    """The run's sensor from a name, a parameter row or a factory (module docstring)."""
    if isinstance(sensor, str):
        return CGM(load_sensor(sensor), minutes, seed)
    if isinstance(sensor, SensorParams):
        return CGM(sensor, minutes, seed)
    built = sensor(minutes, seed)
    if not isinstance(built, Sensor):
        raise InputError("sensor", f"{sensor!r} built {built!r}, which has no read(minute, glucose)")
    return built


def build_pump(pump: PumpSpec) -> InsulinPump:
    """The run's pump from a name, limits or a pump object (module docstring)."""
    if isinstance(pump, str):
        return Pump(load_pump(pump))
    if isinstance(pump, PumpLimits):
        return Pump(pump)
    return pump


def build_rig(patient: Patient, minutes: int, cgm_seed: int | None, *, sensor: SensorSpec = "GuardianRT",
              pump: PumpSpec = "Insulet", plant: PlantConfig | None = None) -> Rig:  # fmt: skip
    """The plant of ``patient``, a sensor for ``minutes`` minutes with noise seed ``cgm_seed``
    (None: noise-free) and a pump.

    Parameters
    ----------
    patient : Patient
        The virtual patient.
    minutes : int
        Length of the run (min).
    cgm_seed : int or None
        The sensor's noise seed; None for a noise-free sensor.
    sensor : str, SensorParams or callable
        A name of ``data/sensor_params.csv``, a parameter row, or ``factory(minutes, seed)``.
    pump : str, PumpLimits or InsulinPump
        A name of ``data/pumps.csv``, limits, or a pump object.
    plant : PlantConfig, optional
        The plant's integration settings (default ``PlantConfig()``).

    Returns
    -------
    Rig
        The plant, sensor and pump.
    """
    plant_ = Plant(patient, plant or PlantConfig())
    return Rig(plant_, build_sensor(sensor, minutes, cgm_seed), build_pump(pump))


def device_record(device: object) -> Any:
    """A device as a result's configuration records it: a name as it is, a parameter row as its
    fields, a user's object or factory by its class's (or function's) module and qualified name
    (so the key of a stored result does not hold a memory address)."""
    if isinstance(device, str):
        return device
    if dataclasses.is_dataclass(device) and not isinstance(device, type):
        return {"kind": type(device).__name__, **dataclasses.asdict(device)}
    kind = device if callable(device) and hasattr(device, "__qualname__") else type(device)
    return f"{getattr(kind, '__module__', '?')}.{getattr(kind, '__qualname__', repr(kind))}"
