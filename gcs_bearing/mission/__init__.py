"""The mission: one YAML file that says what a team flies and how.

A mission names the formation (agents, their targets and the sensing graph), the law
the followers fly, the coordinator's loop, the simulator's truth, the links to the
vehicles, the bus and the safety limits. It is validated once, when it is loaded;
everything downstream receives the frozen :class:`Mission`.

- :mod:`~gcs_bearing.mission.load`: :func:`load_mission` / :func:`parse_mission`, and
  :class:`MissionError`, the refusal that names the file, the field and the reason;
- :mod:`~gcs_bearing.mission.model`: :class:`Mission`, the whole file as one pydantic
  model, and the arrays it derives (:class:`Geometry`);
- the sections, each a frozen pydantic model: :mod:`~gcs_bearing.mission.control`
  (:class:`Protocol`, the law; :class:`Control`, the coordinator's loop),
  :mod:`~gcs_bearing.mission.simulation` (:class:`Simulation`, the simulator's truth),
  :mod:`~gcs_bearing.mission.vehicles` (:class:`Vehicles`, where each vehicle is reached),
  :mod:`~gcs_bearing.mission.bus` (:class:`Bus`, the zenoh bus) and
  :mod:`~gcs_bearing.mission.safety` (:class:`Safety`, the limits the coordinator
  enforces), on the field types of :mod:`~gcs_bearing.mission.fields`;
- :mod:`~gcs_bearing.mission.expressions`: the formulas in a mission, R(t)/Q(t)
  (:class:`Expression`) and φ_i, f_i (:class:`VectorExpression`);
- :mod:`~gcs_bearing.mission.checks`: what refuses a mission beyond its field types, the
  checks across its sections (the formation, the links, the safety limits against the
  formation), and the geofence in words (:func:`fence_text`);
- :mod:`~gcs_bearing.mission.reference`: the field reference in docs/missions.md,
  generated from the models.
"""

from gcs_bearing.mission.bus import Bus, BusSecurity, ZenohConfig
from gcs_bearing.mission.checks import fence_text
from gcs_bearing.mission.control import Control, Protocol
from gcs_bearing.mission.expressions import Expression, VectorExpression
from gcs_bearing.mission.load import MissionError, load_mission, parse_mission
from gcs_bearing.mission.model import Agent, Geometry, Mission
from gcs_bearing.mission.safety import Safety
from gcs_bearing.mission.simulation import Impairments, Simulation
from gcs_bearing.mission.vehicles import VehicleEntry, Vehicles, parse_connection

__all__ = [
    "Agent",
    "Bus",
    "BusSecurity",
    "Control",
    "Expression",
    "Geometry",
    "Impairments",
    "Mission",
    "MissionError",
    "Protocol",
    "Safety",
    "Simulation",
    "VectorExpression",
    "VehicleEntry",
    "Vehicles",
    "ZenohConfig",
    "fence_text",
    "load_mission",
    "parse_connection",
    "parse_mission",
]
