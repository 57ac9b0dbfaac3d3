"""OpenAPS's oref0 / oref1 as a controller of the loop: oref0's own JavaScript (npm ``oref0``,
installed into ``node_modules/`` by ``make``) in one Node process per run (:mod:`.bridge`), the
patient's profile by written rules (:mod:`.profile`), and the pump-like controller around it
(:mod:`.controller`)."""

from study.control.oref0.bridge import BridgeFault, NodeBridge, find_node, find_oref0, unavailable_reason
from study.control.oref0.controller import OrefController
from study.control.oref0.profile import OrefConfig, OrefProfile, oref_profile

__all__ = [
    "BridgeFault",
    "NodeBridge",
    "OrefConfig",
    "OrefController",
    "OrefProfile",
    "find_node",
    "find_oref0",
    "oref_profile",
    "unavailable_reason",
]
