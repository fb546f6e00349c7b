"""The planner's one error hierarchy. Only `planner.cli` turns these into messages and exit codes.

    PlannerError
    ├── YardError          the yard file or geometry is unusable            (exit 2)
    ├── ParameterError     a command-line or API parameter is out of range  (exit 2)
    ├── InfeasiblePlan     no battery-feasible sweep exists for this yard   (exit 2)
    │   └── PackTooSmall         in flight: at the observed consumption a
    │                            full charge cannot fly the next swath      (exit 2)
    ├── PlanFileError      a plan.json cannot be read or fails its schema   (exit 2)
    └── VehicleError       talking to the vehicle failed, or it misbehaves  (exit 1)
        ├── VehicleUnreachable   no autopilot answered in time              (exit 3)
        ├── UploadRejected       the vehicle refused a mission              (exit 1)
        └── ConsumptionUnstable  sorties keep being cut short for low
                                 battery although planned to fit            (exit 1)

Every message is one line that names the problem (and, for geometry, the place).
"""

from __future__ import annotations


class PlannerError(Exception):
    """Base of every error the planner raises on purpose."""


class YardError(PlannerError):
    """The yard GeoJSON is unreadable, malformed or geometrically unusable."""


class ParameterError(PlannerError):
    """A planning parameter (altitude, speed, battery, ...) is out of its valid range."""


class InfeasiblePlan(PlannerError):
    """The yard cannot be swept within the battery budget (or at all) with these parameters."""


class PlanFileError(PlannerError):
    """A plan.json file is missing, not JSON, or does not follow docs/plan.schema.json."""


class PackTooSmall(InfeasiblePlan):
    """At the consumption observed in flight, a full charge less the reserve cannot fly even
    the first swath left (with the way there and back): the plan needs a bigger pack."""


class VehicleError(PlannerError):
    """Communication with the vehicle failed, or the vehicle does not behave as it must."""


class VehicleUnreachable(VehicleError):
    """No autopilot answered on the connection within the timeout."""


class UploadRejected(VehicleError):
    """The vehicle refused the mission upload or start."""


class ConsumptionUnstable(VehicleError):
    """Two sorties in a row were sent home for low battery before covering any new swath,
    although the consumption estimate they were planned with said they fit."""
