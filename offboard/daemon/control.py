"""Builds the daemon's default controller: the predictive law with the autopilot's parameters.

PX4's MPC_THR_HOVER replaces the configured hover thrust when it was read and is usable
(inside the configured thrust range); MPC_TILTMAX_AIR lowers the configured tilt limit when it
is smaller (the stricter of the two wins). Values that were not read leave the config as is.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from offboard.control.interface import PredictiveController
from offboard.control.params import DEFAULT, ControllerParams
from offboard.control.position import PositionParams


def position_params_with_autopilot(
    params: ControllerParams | PositionParams | None, autopilot: dict[str, float]
) -> tuple[PositionParams, list[str]]:
    """The position-loop parameters to fly with, and a line per autopilot value applied or not."""
    if params is None:
        params = DEFAULT
    pos = params.position if isinstance(params, ControllerParams) else params
    notes: list[str] = []
    changes: dict[str, Any] = {}  # float values; Any: replace(**changes) spans fields of several types
    hover = autopilot.get("MPC_THR_HOVER")
    if hover is not None:
        if math.isfinite(hover) and pos.thrust_min_norm < hover < pos.thrust_max_norm:
            changes["hover_thrust_norm"] = float(hover)
            notes.append(f"hover thrust {hover:g} from MPC_THR_HOVER")
        else:
            notes.append(
                f"MPC_THR_HOVER = {hover:g} is outside the thrust range "
                f"({pos.thrust_min_norm:g}, {pos.thrust_max_norm:g}); keeping "
                f"{pos.hover_thrust_norm:g}"
            )
    tilt = autopilot.get("MPC_TILTMAX_AIR")
    if tilt is not None:
        if math.isfinite(tilt) and 0.0 < tilt < 90.0 and tilt < pos.tilt_max_deg:
            changes["tilt_max_deg"] = float(tilt)
            notes.append(f"tilt limit {tilt:g} deg from MPC_TILTMAX_AIR")
        else:
            notes.append(f"tilt limit {pos.tilt_max_deg:g} deg (MPC_TILTMAX_AIR = {tilt:g})")
    if changes:
        pos = dataclasses.replace(pos, **changes)
    return pos, notes


def build_predictive_controller(
    params: ControllerParams | PositionParams | None, autopilot: dict[str, float], mission: Any
) -> tuple[PredictiveController, list[str]]:
    pos, notes = position_params_with_autopilot(params, autopilot)
    return PredictiveController(pos, getattr(mission, "zones", ())), notes
