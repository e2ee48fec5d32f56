"""The parameter protocol (MAVLink developer guide, "Parameter Protocol") over the vessel's
typed table :mod:`autopilot.vessel.params`: PARAM_REQUEST_LIST -> every PARAM_VALUE in table
order; PARAM_REQUEST_READ by index or name -> that PARAM_VALUE; PARAM_SET -> checked against the
parameter's range and the table's combinations, persisted to the state directory, put in force
and broadcast as PARAM_VALUE to every ground station. A refused or unsaved PARAM_SET answers
the value in force (unchanged) and says why in a STATUSTEXT. All values travel as REAL32.

The values in force: the defaults, then the scenario's, then what PARAM_SET stored
(:meth:`ParameterService.load`; a damaged store is ignored with a warning).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mavlink.link import Address
from autopilot.scenario import Scenario
from autopilot.vessel.output import CoreOutput, Link, To
from autopilot.vessel.params import PARAM_SPECS, PARAM_TABLE, ParamError, Params, params_for_vessel
from autopilot.vessel.persist import StateFileError
from autopilot.vessel.senders import CommandSenders

if TYPE_CHECKING:
    from autopilot.vessel.core import VesselCore, VesselStore

#: The parameter-protocol messages this service takes.
PARAM_MESSAGES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})


def for_vessel(msg: mavlink.MAVLink_message, sysid: int) -> bool:
    """The message is addressed to this vessel's autopilot (or broadcast)."""
    return msg.target_system in (0, sysid) and msg.target_component in (0, mavlink.MAV_COMP_ID_AUTOPILOT1)


class ParameterService:
    """The vessel's parameters in force and their protocol."""

    def __init__(self, core: "VesselCore", *, scenario: Scenario, store: "VesselStore") -> None:
        self.core = core
        self.store = store
        #: what went wrong loading the store (STATUSTEXT warnings at start), if anything
        self.warnings: list[str] = []
        self.overrides = self._load_overrides(scenario)
        self.params: Params = params_for_vessel(scenario, overrides=self.overrides)

    def _load_overrides(self, scenario: Scenario) -> dict[str, float]:
        try:
            overrides = self.store.load_params()
            params_for_vessel(scenario, overrides=overrides)
        except (StateFileError, ParamError) as exc:
            self.warnings.append(f"Stored parameters ignored: {exc}")
            return {}
        return overrides

    def value_message(self, name: str) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), float(self.params[name]),
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(PARAM_TABLE),
                                                   self.params.index_of(name))

    def handle(self, out: CoreOutput, msg: mavlink.MAVLink_message, addr: Address) -> None:
        """A PARAM_* message (:data:`PARAM_MESSAGES`) from the ground station at ``addr``."""
        if not for_vessel(msg, self.core.sysid):
            return
        mtype = msg.get_type()
        if mtype == "PARAM_REQUEST_LIST":
            for spec in PARAM_TABLE:
                out.send(Link.GCS, self.value_message(spec.name), addr)
        elif mtype == "PARAM_REQUEST_READ":
            name = self._name(msg.param_index, msg.param_id)
            if name is not None:
                out.send(Link.GCS, self.value_message(name), addr)
        elif mtype == "PARAM_SET":
            self._set(out, msg, addr)

    @staticmethod
    def _name(index: int, param_id: str) -> str | None:
        if index >= 0:
            return PARAM_TABLE[index].name if index < len(PARAM_TABLE) else None
        return param_id if param_id in PARAM_SPECS else None

    def _set(self, out: CoreOutput, msg: mavlink.MAVLink_message, addr: Address) -> None:
        name = msg.param_id
        if msg.get_srcSystem() not in CommandSenders(self.core):  # only a ground station may set
            if name in PARAM_SPECS:
                out.send(Link.GCS, self.value_message(name), addr)  # the value in force, unchanged
            self.core.commands.refuse(out, msg.get_srcSystem())
            return
        if name not in PARAM_SPECS:
            self.core.announce(out, mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET {name[:16]}: no such parameter")
            return
        try:
            new = self.params.with_values({name: float(msg.param_value)})
        except ParamError as exc:
            out.send(Link.GCS, self.value_message(name), addr)  # the value in force, unchanged
            self.core.announce(out, mavlink.MAV_SEVERITY_WARNING, f"PARAM_SET refused: {exc}")
            return
        overrides = dict(self.overrides, **{name: new[name]})
        try:
            self.store.save_params(overrides)
        except OSError as exc:
            out.send(Link.GCS, self.value_message(name), addr)
            self.core.announce(out, mavlink.MAV_SEVERITY_ERROR, f"PARAM_SET {name}: not saved ({exc.strerror})")
            return
        self.overrides, self.params = overrides, new
        self.core.pilot.set_params(new)
        out.send(Link.GCS, self.value_message(name), To.GROUND_STATIONS)
        if addr not in self.core.ground_stations.addresses:
            out.send(Link.GCS, self.value_message(name), addr)
