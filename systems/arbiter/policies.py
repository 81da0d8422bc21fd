"""The robot's policies: how the arbiter sets trust and which of its modes it uses.

Every policy is a dataclass (``controller.policy`` in a scenario, a
YAML tag such as ``!TrustSafeStopConfig {}``, or one of its shorthand names)
that implements :class:`Policy`; the arbiter calls nothing else.
"""

import dataclasses as dc
import typing

import numpy as np


def trust(u_hat_h: np.ndarray, u_h_measured: np.ndarray, delta_thr: float) -> float:
    """Equation (5): 1 - min(1, ||u_hat^h_t - u^h_{t-Ts}|| / delta_thr), the
    norm over the whole 6-vector (N and N·m), as the paper writes it."""
    return 1.0 - min(1.0, float(np.linalg.norm(u_hat_h - u_h_measured)) / delta_thr)


class Policy(typing.Protocol):
    """What :class:`~cotransport.systems.arbiter.arbitration.TrustArbiter` asks a policy."""

    @property
    def name(self) -> str:
        """The policy's name in logs, summaries and study tables."""

    safe_stop: bool  # whether condition (8) may switch to the safe stop
    inferred_zone: bool  # whether condition (IO) adds the points of equation (6)
    # Whether alpha comes from trust, so that the arbiter's memory of
    # persistent opposition (ArbiterSettings.opposition) may lower it.
    uses_trust: bool

    def problems(self) -> typing.Iterable[tuple]:
        """(field, problem) for every bad value."""

    def alpha(self, u_hat_h: np.ndarray, u_h_measured: np.ndarray, delta_thr: float) -> float:
        """The trust alpha_t in [0, 1] of this tick."""


@dc.dataclass
class TrustSafeStopConfig:
    """The paper's policy: trust (5), policy (7) with the safe stop (8);
    with ``inferred_zone`` also the inferred obstacle zone (6).
    Shorthands: ``trust_safe_stop``, ``trust_safe_stop_io``."""

    # Add the virtual obstacle points of equation (6) under condition (IO).
    inferred_zone: bool = False

    safe_stop: typing.ClassVar[bool] = True
    uses_trust: typing.ClassVar[bool] = True
    shorthands: typing.ClassVar[dict] = {"trust_safe_stop": {}, "trust_safe_stop_io": {"inferred_zone": True}}

    @property
    def name(self) -> str:
        return "trust_safe_stop_io" if self.inferred_zone else "trust_safe_stop"

    def problems(self):
        return ()

    def alpha(self, u_hat_h, u_h_measured, delta_thr) -> float:
        return trust(u_hat_h, u_h_measured, delta_thr)


@dc.dataclass
class TrustConfig:
    """Trust (5) and policy (7) without the safe stop. Shorthand: ``trust``."""

    safe_stop: typing.ClassVar[bool] = False
    inferred_zone: typing.ClassVar[bool] = False
    uses_trust: typing.ClassVar[bool] = True
    shorthands: typing.ClassVar[dict] = {"trust": {}}
    name: typing.ClassVar[str] = "trust"

    def problems(self):
        return ()

    def alpha(self, u_hat_h, u_h_measured, delta_thr) -> float:
        return trust(u_hat_h, u_h_measured, delta_thr)


@dc.dataclass
class MpcOnlyConfig:
    """The paper's baseline: alpha = 1, the robot applies u*r whatever the
    human does. Shorthand: ``mpc_only``."""

    safe_stop: typing.ClassVar[bool] = False
    inferred_zone: typing.ClassVar[bool] = False
    uses_trust: typing.ClassVar[bool] = False  # alpha is fixed: no memory of opposition lowers it
    shorthands: typing.ClassVar[dict] = {"mpc_only": {}}
    name: typing.ClassVar[str] = "mpc_only"

    def problems(self):
        return ()

    def alpha(self, u_hat_h, u_h_measured, delta_thr) -> float:
        return 1.0


@dc.dataclass
class FollowerConfig:
    """alpha = 0: the robot only follows the human. Shorthand: ``follower``."""

    safe_stop: typing.ClassVar[bool] = False
    inferred_zone: typing.ClassVar[bool] = False
    uses_trust: typing.ClassVar[bool] = False
    shorthands: typing.ClassVar[dict] = {"follower": {}}
    name: typing.ClassVar[str] = "follower"

    def problems(self):
        return ()

    def alpha(self, u_hat_h, u_h_measured, delta_thr) -> float:
        return 0.0
