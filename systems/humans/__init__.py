"""Simulated humans: systems that output the human's wrench u^h on the object.

See :mod:`~cotransport.systems.humans.base` for what a human is and is
given. The models, each chosen by its config dataclass:

* :class:`BlendedHuman` (``BlendedHumanConfig``): the leader/follower model
  of the project's studies (its route: :mod:`~cotransport.systems.humans.route`;
  the model and its sources: ``docs/human.md``);
* :class:`ImpedanceHuman` (``ImpedanceHumanConfig``): a person's arm as an
  impedance about the way it intends, with an effort that builds while it
  disagrees (the person of the paper's experiment, ``docs/human.md``);
* :class:`ReplayHuman` (``ReplayHumanConfig``): a recorded CSV profile;
* :class:`LiveHuman` (``LiveHumanConfig``): a person in the Meshcat page;
* :class:`OracleFollowerFixture` (``OracleFollowerConfig``): a test fixture
  that reads u*;
* :class:`AdversaryHuman` (``AdversaryHumanConfig``): reads the object's
  state and pushes toward what the robot knows (the falsifier's closed-loop
  strategies).
"""

from cotransport.systems.humans.adversary import AdversaryHuman, AdversaryHumanConfig
from cotransport.systems.humans.base import INTENT_NAMES, HumanIntent, HumanTask
from cotransport.systems.humans.blended import BlendedHuman, BlendedHumanConfig, plan_waypoints
from cotransport.systems.humans.impedance import HandCommand, ImpedanceHuman, ImpedanceHumanConfig
from cotransport.systems.humans.live import LiveHuman, LiveHumanConfig
from cotransport.systems.humans.minimum_jerk import MinimumJerkPath
from cotransport.systems.humans.oracle import OracleFollowerConfig, OracleFollowerFixture
from cotransport.systems.humans.replay import ReplayError, ReplayHuman, ReplayHumanConfig, load_force_profile

__all__ = ["INTENT_NAMES", "AdversaryHuman", "AdversaryHumanConfig", "BlendedHuman", "BlendedHumanConfig", "HandCommand", "HumanIntent", "ImpedanceHuman",
           "ImpedanceHumanConfig", "HumanTask", "LiveHuman",
           "LiveHumanConfig", "MinimumJerkPath", "OracleFollowerConfig", "OracleFollowerFixture",
           "ReplayError", "ReplayHuman", "ReplayHumanConfig", "load_force_profile", "plan_waypoints"]
