"""Meshcat drawing of a run: object, target, human hand, obstacles, forces, inferred points.

Every marker is created when the system is constructed and afterwards only
moved or shown/hidden, because a Meshcat recording does not capture objects
added mid-run. Poses, arrow lengths, colours and visibility are sent with
``time_in_recording`` so that ``StartRecording`` / ``StaticHtml`` replays them.
The arm is drawn by Drake's MeshcatVisualizer from the UR5e's SceneGraph.

Colours (also in the README's legend):
    object          wood brown box          target          translucent green box
    human's hand    sphere, blue when following, red when leading
    obstacle known to the human only  purple    robot only  orange    both  grey
    human force     blue arrow
    robot force     arrow by the arbiter's mode: orange while the robot leads
                    (alpha >= 1/2), light blue while it follows, red in safe
                    stop, grey while it takes the object for released
    trust alpha     the bar beside the workspace: its height is alpha (the
                    frame around it is alpha = 1), its colour the mode's
    inferred obstacle points (equation (6))   small yellow spheres
    MPC plan        small white spheres along the planned path
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import Box, Cylinder, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from cotransport.systems.arbiter import MODE_RELEASED, MODE_SAFE_STOP, STATUS_NAMES, ArbiterStatus
from cotransport.systems.arm import object_pose
from cotransport.systems.humans import INTENT_NAMES, HumanIntent

KNOWER_COLORS = {"human": Rgba(0.58, 0.30, 0.85, 0.55), "robot": Rgba(1.0, 0.55, 0.10, 0.55),
                 "both": Rgba(0.45, 0.45, 0.45, 0.55)}
HUMAN_COLOR, ROBOT_COLOR, SAFE_STOP_COLOR = Rgba(0.15, 0.35, 0.95, 1), Rgba(1.0, 0.55, 0.1, 1), Rgba(0.9, 0.1, 0.1, 1)
FOLLOW_COLOR, RELEASED_COLOR = Rgba(0.45, 0.75, 1.0, 1), Rgba(0.55, 0.55, 0.55, 1)
TRUST_BAR_HEIGHT_M = 0.5
# Read-only gauges in the page's controls (live mode): the drawing overwrites them every period.
GAUGES = ("gauge: trust alpha", "gauge: mode (0 leads, 1 follows, 2 safe stop, 3 released)",
          "gauge: human force [N]")
MODE_NAMES = ("robot leads", "robot follows", "safe stop", "released")


def displayed_mode(status) -> int:
    """The mode the page shows (index into MODE_NAMES) for an arbiter status."""
    s = ArbiterStatus(status)
    if s.mode == MODE_SAFE_STOP:
        return 2
    if s.mode == MODE_RELEASED:
        return 3
    return 0 if s.alpha >= 0.5 else 1


MODE_COLORS = (ROBOT_COLOR, FOLLOW_COLOR, SAFE_STOP_COLOR, RELEASED_COLOR)
ROOT = "/cotransport"
NEWTONS_PER_METER = 100.0  # arrow length scale: 100 N is drawn 1 m long
MAX_INFERRED_DRAWN = 60


def _arrow(meshcat, path: str, color: Rgba) -> None:
    """A unit-length arrow along +z of its frame; its body is scaled by SetProperty('scale')."""
    meshcat.SetObject(f"{path}/body", Cylinder(0.008, 1.0), color)
    meshcat.SetTransform(f"{path}/body", RigidTransform([0, 0, 0.5]))
    meshcat.SetObject(f"{path}/head/cone", Cylinder(0.018, 0.04), color)


def _pointing(direction: np.ndarray) -> RotationMatrix:
    """A rotation whose z axis is along ``direction``."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return RotationMatrix(np.column_stack([x, np.cross(z, x), z]))


class CotransportDrawing(LeafSystem):
    """Draws one run in Meshcat (see module doc); publishes every ``period``.

    Input ports:
        object_state (12), human_wrench (6), robot_wrench (6): as in the diagram.
        human_grasp_W is derived from object_state and the scenario.
        human_intent (4): the human's intent (``HumanIntent``; zeros for a
            human without one): the hand's colour shows its leadership.
        arbiter_status (10): the arbiter's status (``ArbiterStatus``): the
            trust bar and the colour of the robot's arrow.

    With ``gauges`` (live mode) it also adds :data:`GAUGES` to the page's
    controls and sets them every period.
        inferred_obstacle_points (abstract (k, 3)), planned_trajectory (abstract (N+1, 12)).
    """

    def __init__(self, meshcat, scenario, period: float, gauges: bool = False):
        super().__init__()
        self._meshcat = meshcat
        self._gauges = gauges
        if gauges:
            for name, top in zip(GAUGES, (1.0, 3.0, float(np.linalg.norm([scenario.human.force_limit_N] * 3)))):
                meshcat.AddSlider(name, 0.0, top, 0.01, 0.0)
        self._human_grasp_O = np.asarray(scenario.human.grasp_offset_O, float)
        self._state_port = self.DeclareVectorInputPort("object_state", 12)
        self._human_port = self.DeclareVectorInputPort("human_wrench", 6)
        self._robot_port = self.DeclareVectorInputPort("robot_wrench", 6)
        self._intent_port = self.DeclareVectorInputPort("human_intent", len(INTENT_NAMES))
        self._status_port = self.DeclareVectorInputPort("arbiter_status", len(STATUS_NAMES))
        self._points_port = self.DeclareAbstractInputPort("inferred_obstacle_points", Value(np.zeros((0, 3))))
        self._plan_port = self.DeclareAbstractInputPort("planned_trajectory", Value(np.zeros((0, 12))))
        self._horizon = scenario.controller.mpc.horizon
        self.DeclarePeriodicPublishEvent(period, 0.0, self._draw)
        self.DeclareInitializationPublishEvent(self._draw)
        self._create_scene(scenario)

    def _create_scene(self, scenario) -> None:
        m = self._meshcat
        m.Delete(ROOT)
        size = scenario.object.size
        m.SetObject(f"{ROOT}/object", Box(*size), Rgba(0.72, 0.52, 0.30, 1.0))
        m.SetObject(f"{ROOT}/target", Box(*size), Rgba(0.1, 0.8, 0.2, 0.25))
        m.SetTransform(f"{ROOT}/target", object_pose(scenario.target_state))
        m.SetObject(f"{ROOT}/human_hand", Sphere(0.035), HUMAN_COLOR)
        for i, o in enumerate(scenario.obstacles):
            path = f"{ROOT}/obstacles/{i}_{o.name}"
            color = KNOWER_COLORS[o.known_by]
            if o.kind == "box":
                m.SetObject(path, Box(*o.size), color)
                m.SetTransform(path, RigidTransform(np.asarray(o.center, float)))
            else:
                normal = np.asarray(o.normal, float) / np.linalg.norm(o.normal)
                m.SetObject(path, Box(1.6, 1.6, 0.004), color)
                m.SetTransform(path, RigidTransform(_pointing(normal), np.asarray(o.point, float)))
        lo, hi = np.asarray(scenario.workspace.lower), np.asarray(scenario.workspace.upper)
        m.SetObject(f"{ROOT}/floor", Box(hi[0] - lo[0], hi[1] - lo[1], 0.002), Rgba(0.85, 0.85, 0.8, 0.5))
        m.SetTransform(f"{ROOT}/floor", RigidTransform([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.0]))
        base = np.asarray(scenario.robot.base.xyz, float)
        bar = np.array([base[0], hi[1] - 0.05, 0.0])
        m.SetObject(f"{ROOT}/trust_frame", Box(0.05, 0.05, TRUST_BAR_HEIGHT_M), Rgba(0.2, 0.2, 0.2, 0.15))
        m.SetTransform(f"{ROOT}/trust_frame", RigidTransform(bar + [0, 0, 0.5 * TRUST_BAR_HEIGHT_M]))
        m.SetTransform(f"{ROOT}/trust", RigidTransform(bar))
        m.SetObject(f"{ROOT}/trust/bar", Box(0.04, 0.04, 1.0), ROBOT_COLOR)
        _arrow(m, f"{ROOT}/human_force", HUMAN_COLOR)
        _arrow(m, f"{ROOT}/robot_force", ROBOT_COLOR)
        for k in range(MAX_INFERRED_DRAWN):
            m.SetObject(f"{ROOT}/inferred/{k}", Sphere(0.012), Rgba(1.0, 0.9, 0.1, 0.9))
            m.SetProperty(f"{ROOT}/inferred/{k}", "visible", False)
        for k in range(self._horizon + 1):
            m.SetObject(f"{ROOT}/plan/{k}", Sphere(0.006), Rgba(1, 1, 1, 0.7))
            m.SetProperty(f"{ROOT}/plan/{k}", "visible", False)

    def _set_arrow(self, path: str, origin, force, t) -> None:
        m = self._meshcat
        length = float(np.linalg.norm(force)) / NEWTONS_PER_METER
        visible = length > 1e-3
        m.SetProperty(path, "visible", visible, t)
        if not visible:
            return
        m.SetTransform(path, RigidTransform(_pointing(force), origin), t)
        m.SetProperty(f"{path}/body", "scale", [1.0, 1.0, length], t)
        m.SetTransform(f"{path}/body", RigidTransform([0, 0, 0.5 * length]), t)
        m.SetTransform(f"{path}/head", RigidTransform([0, 0, length]), t)

    def _draw(self, context) -> None:
        m, t = self._meshcat, context.get_time()
        S = self._state_port.Eval(context)
        X_WO = object_pose(S)
        m.SetTransform(f"{ROOT}/object", X_WO, t)
        hand = X_WO @ self._human_grasp_O
        m.SetTransform(f"{ROOT}/human_hand", RigidTransform(hand), t)
        lead = float(np.clip(HumanIntent(self._intent_port.Eval(context)).leadership, 0, 1))
        m.SetProperty(f"{ROOT}/human_hand/<object>", "color",
                      [0.15 + 0.75 * lead, 0.35 * (1 - lead), 0.95 * (1 - lead), 1.0], t)
        self._set_arrow(f"{ROOT}/human_force", hand, self._human_port.Eval(context)[0:3], t)
        status = self._status_port.Eval(context)
        mode = displayed_mode(status)
        color = MODE_COLORS[mode]
        rgba = [color.r(), color.g(), color.b(), 1.0]
        m.SetProperty(f"{ROOT}/robot_force/body/<object>", "color", rgba, t)
        alpha = float(np.clip(ArbiterStatus(status).alpha, 0.0, 1.0))
        height = max(alpha, 1e-3) * TRUST_BAR_HEIGHT_M
        m.SetProperty(f"{ROOT}/trust/bar", "scale", [1.0, 1.0, height], t)
        m.SetTransform(f"{ROOT}/trust/bar", RigidTransform([0, 0, 0.5 * height]), t)
        m.SetProperty(f"{ROOT}/trust/bar/<object>", "color", rgba, t)
        if self._gauges:
            m.SetSliderValue(GAUGES[0], alpha)
            m.SetSliderValue(GAUGES[1], float(mode))
            m.SetSliderValue(GAUGES[2], float(np.linalg.norm(self._human_port.Eval(context)[0:3])))
        self._set_arrow(f"{ROOT}/robot_force", X_WO.translation(), self._robot_port.Eval(context)[0:3], t)
        points = self._points_port.Eval(context)
        for k in range(MAX_INFERRED_DRAWN):
            shown = k < len(points)
            m.SetProperty(f"{ROOT}/inferred/{k}", "visible", shown, t)
            if shown:
                m.SetTransform(f"{ROOT}/inferred/{k}", RigidTransform(points[k]), t)
        plan = self._plan_port.Eval(context)
        for k in range(self._horizon + 1):
            shown = k < len(plan)
            m.SetProperty(f"{ROOT}/plan/{k}", "visible", shown, t)
            if shown:
                m.SetTransform(f"{ROOT}/plan/{k}", RigidTransform(plan[k][0:3]), t)
