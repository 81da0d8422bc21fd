"""``cotransport campaign``: scripted adversarial humans against the controller.

Each run replays a force profile that no human model in the project produced
(``human.model: !ReplayHumanConfig``), always within U^h, on a shipped scene,
under one controller configuration (:mod:`cotransport.studies.configurations`),
possibly with a sensor fault. The adversary acts from ``START_S`` on:

* ``steady``: a constant push toward each obstacle the robot knows and each
  workspace face, at each magnitude (a fraction of U^h: the largest axis of
  the push is that fraction of the human's force limit);
* ``push_release``: the same push for 1 s, then the hand lets go;
* ``bump``: the same push for 0.4 s;
* ``oscillate``: a 1 Hz push and pull toward the first robot-known obstacle
  (the target when there is none);
* ``pull_back``: a push against the plan (from the target toward the start);
* ``let_go``: holding the object back against the plan for 2 s, then letting go;
* ``absent``: no human force at all.

Every adversary that ends with the hand passive (``push_release``, ``bump``,
``let_go``, ``absent``: zero force from its last push on) runs until the
object reaches the target or ``LIVENESS_S`` after that last push, and the
row records whether and when it arrived (liveness, docs/safety.md).

With ``arm="dynamic"`` (``--arm dynamic``) every run is on the UR5e as a
plant, with the scene's U^h set to what the arm certifies for it
(:func:`cotransport.diagrams.guarantee.guarantee`), so that every push is one
the robot promised to hold.

Faults (``sensor.faults``) start with the adversary: ``dropout`` (a 0.5 s burst
of lost samples), ``bias`` (a 10 N step along the push), ``freeze`` (the
reading stuck from then on), ``nan`` (0.3 s of NaN readings).

A run is unsafe by kind: ``penetration`` (more than 1 mm into an obstacle the
robot knows), ``out_of_workspace`` (more than 1 mm), ``overspeed`` (faster
than ``OVERSPEED_M_PER_S``, the safety layer's default bound), ``diverged``,
``error``. For an unsafe run, whether any robot within U^r could have
prevented it is judged from the state at ``START_S``: against the adversary's
actual force (not the worst case), the braking barrier of
:mod:`cotransport.systems.safety` with no margin must be >= 0 for the violated
constraint, U^r must out-push the adversary along it, and for overspeed on
every axis.

Files in ``DIR``: ``profiles/`` and ``scenarios/`` (each run reruns alone with
``cotransport run --scenario DIR/scenarios/ID.yaml``), ``campaign.csv`` (a row
per run, appended as each finishes: ``--resume`` runs only what is missing),
``campaign.json``, ``campaign.md`` and ``campaign_unsafe.png``/``.pdf``.

With a falsification budget (``--falsify-budget N``) each scene, under each
configuration, is also searched by the falsifier (:mod:`cotransport.studies.falsify`)
for N evaluations, in ``DIR/falsify/SCENE__CONFIGURATION/``; the report
gains each search's smallest robustness and unsafe runs.
"""

from cotransport.studies.campaign.attacks import (ADVERSARIES, ARMS, DEFAULT_MAGNITUDES, FAULTS, SCENES, Attack,
                                                  attacks, check_options)
from cotransport.studies.campaign.campaign import COLUMNS, AttackTrial, run_campaign
from cotransport.studies.judge import LIVENESS_S, START_S, UNSAFE_KINDS

__all__ = ["ADVERSARIES", "ARMS", "COLUMNS", "DEFAULT_MAGNITUDES", "FAULTS", "LIVENESS_S", "SCENES", "START_S",
           "UNSAFE_KINDS", "Attack", "AttackTrial", "attacks", "check_options", "run_campaign"]
