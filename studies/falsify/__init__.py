"""``cotransport falsify``: search the human's wrench within U^h for the run that breaks the safety property.

The property (signal temporal logic, computed offline by ``rtamt`` on the
run's one measure of clearance, :mod:`cotransport.diagrams.clearance`)::

    always( (d_robot + 0.001 >= 0) and (ws_margin + 0.0005 >= 0) and (Ts * (1.02 - speed) >= 0) )

d_robot the signed distance to the nearest robot-known obstacle (m), ws_margin
the margin to the workspace (m), speed (m/s), Ts the controller period: the
object never more than 1 mm into what the robot knows, never 0.5 mm out of
the workspace, never faster than 1.02 m/s. Its robustness (m) is < 0 exactly
when a run violates it. CMA-ES (``cma``) minimises it over families of human
wrench (:data:`FAMILIES`): piecewise-constant force and torque profiles, and
the closed-loop strategies of :class:`~cotransport.systems.humans.AdversaryHumanConfig`,
one optimiser per family, generations given to the families in turn and then
mostly to the one whose best is lowest.

Files in ``OUT``: ``falsify_spec.json`` (what the search is), ``evaluations.csv``
(a row per evaluation, appended as each finishes), ``worst/scenario.yaml``
with ``worst/human_wrench.csv`` (the worst run found, its human's wrench
replayed at its own period: ``cotransport run --scenario OUT/worst/scenario.yaml``
reruns it), ``convergence.png``/``.pdf`` and ``falsify.json``. ``--resume``
replays each optimiser's ask/tell sequence from the seed with the finished
evaluations' results and runs only the missing ones. ``docs/falsification.md``
says more.
"""

from cotransport.studies.falsify.evaluation import COLUMNS, Evaluation, stl_robustness
from cotransport.studies.falsify.families import FAMILIES
from cotransport.studies.falsify.search import choose_family, run_falsification
from cotransport.studies.falsify.spec import SearchSpec, base_scenario, check_spec

__all__ = ["COLUMNS", "FAMILIES", "Evaluation", "SearchSpec", "base_scenario", "check_spec", "choose_family",
           "run_falsification", "stl_robustness"]
