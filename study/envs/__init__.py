"""Reinforcement-learning environments on the suite's own plant, CGM and pump (the extra ``gym``).

Importing this package registers :data:`ENV_ID` with gymnasium (entry point
``study.envs.glucose:GlucoseEnv``), so that ``gymnasium.make("study/T1D-v0", patient="adult#001")``
builds a :class:`GlucoseEnv`; ``gymnasium.make("study.envs:study/T1D-v0")`` imports it on the way.
``import study`` does not import this package, so gymnasium stays optional.
"""

from __future__ import annotations

try:
    import gymnasium
except ModuleNotFoundError as exc:  # one line that says how to get it, not a bare import error
    raise ModuleNotFoundError(
        "study.envs needs gymnasium, the optional extra 'gym': pip install 'gpmpc-study[gym]' "
        "(in this repository: make .venv/.installed, which installs it)"
    ) from exc

from study.envs.glucose import GlucoseEnv

#: the registered id of :class:`GlucoseEnv`
ENV_ID = "study/T1D-v0"

if ENV_ID not in gymnasium.registry:  # a second import (e.g. a reload) would warn of an override
    gymnasium.register(id=ENV_ID, entry_point="study.envs.glucose:GlucoseEnv")

__all__ = ["ENV_ID", "GlucoseEnv"]
