"""Natural-gait objectives: fitness for motion that reads as a walk, a run or a turn, not just distance.

A plain ``walk`` scores the COM's displacement along +x, which a broadside skitter, a tumble or a spin
along an arc earns as well as a walk. The natural-gait tasks score what an animator sees, from the frames
the evaluator records (:mod:`crawlies.creatures.gait_batch`, the same metrics ``crawlies gait`` reports):

    fitness = L · (r(d_fwd / L) − Σ_i w_i · max(0, m_i − t_i))          [m]

with L the body length, d_fwd the distance travelled along the body's own heading (lateral motion earns
nothing and costs ``lateral_weight``), r the distance reward — d itself up to ``max_body_lengths`` (per
10 s), a tenth of each body length past it, so that past a walking pace a gait gains more by walking
better than by going faster — and one hinge per metric m_i with its target t_i and weight w_i
[body lengths per unit of the metric]: stance slip, flight (frames with no foot down), ground contact
by anything but feet, net yaw (turns: yaw off the commanded rate), heading error, body tilt, duty factors
outside their band, backward surges, jitter (motion energy above twice the controller's frequency; off by
default), and forward distance short of a minimum. The hinges are zero inside
the targets, so a gait that meets them all is ranked by distance alone; the minimum-distance hinge and
the slip hinge (slip is undefined, and capped, for a body that does not travel) make standing still
score far below any walk, and the flight and foot-contact hinges close the leaps and belly-slides that a
slip penalty alone invites (the experiments behind these choices are in benchmarks/gait/).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.gait_batch import GaitTerms

#: The natural-gait task names, and what each changes from the natural walk's defaults.
GAIT_TASKS = ("natural-walk", "run", "turn-left", "turn-right")
#: A stance slip ratio above this (or undefined: no travel) counts as this much [-].
SLIP_CAP = 3.0


@dataclass(frozen=True)
class GaitObjective:
    """Targets and weights of a natural-gait task (weights in body lengths per unit of the metric).

    Attributes:
        slip_target, slip_weight: Stance slip (foot speed in stance / COM speed) [-].
        flight_target, flight_weight: Share of frames with no foot on the ground [-].
        contact_target, contact_weight: Share of ground contacts made by nodes that are not feet [-].
        yaw_target_deg, yaw_weight: |net yaw − commanded yaw| [deg] (per degree).
        heading_target_deg, heading_weight: Speed-weighted heading error [deg] (per degree).
        tilt_target_deg, tilt_weight: Mean body tilt from upright [deg] (per degree).
        duty_low, duty_high, duty_weight: Band of every foot's duty factor [-]; the mean distance outside it.
        backward_target, backward_weight: Share of frames moving backward along the heading [-].
        jitter_target, jitter_weight: Share of the motion energy above twice the controller's frequency [-]
            (vibration, shaking); no cost for a controller without one frequency (expression trees, a CPG with a
            frequency per channel). With contact feedback the stride runs slower than the controller's
            frequency, so the share is measured against a frequency a little too high.
        min_body_lengths, distance_weight: Forward distance below which every missing body length costs
            ``distance_weight`` body lengths (per 10 s of evaluation).
        max_body_lengths: Forward distance (per 10 s) past which each body length earns only
            ``excess_reward`` (0: no limit).
        excess_reward: See ``max_body_lengths``.
        lateral_weight: Body lengths lost per body length of |lateral drift|.
        yaw_rate_deg: Commanded yaw rate [deg/s] (turns; positive left).
        target_speed: ``run``: forward speed [body lengths/s] below which every missing body length per
            second costs ``speed_weight`` body lengths (0: none).
        speed_weight: See ``target_speed``.
    """

    slip_target: float = 0.12
    slip_weight: float = 25.0
    flight_target: float = 0.05
    flight_weight: float = 20.0
    contact_target: float = 0.05
    contact_weight: float = 60.0
    yaw_target_deg: float = 10.0
    yaw_weight: float = 0.25
    heading_target_deg: float = 10.0
    heading_weight: float = 0.25
    tilt_target_deg: float = 8.0
    tilt_weight: float = 2.0
    duty_low: float = 0.3
    duty_high: float = 0.8
    duty_weight: float = 10.0
    backward_target: float = 0.05
    backward_weight: float = 10.0
    jitter_target: float = 0.3
    jitter_weight: float = 0.0
    min_body_lengths: float = 3.0
    distance_weight: float = 10.0
    max_body_lengths: float = 6.0
    excess_reward: float = 0.1
    lateral_weight: float = 1.0
    yaw_rate_deg: float = 0.0
    target_speed: float = 0.0
    speed_weight: float = 10.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"task.gait.{f.name}: expected a finite number, got {value!r}")
            if f.name != "yaw_rate_deg" and value < 0:
                raise ValueError(f"task.gait.{f.name}: expected a number >= 0, got {value!r}")
        if not self.duty_low <= self.duty_high <= 1.0:
            raise ValueError(f"task.gait: expected 0 <= duty_low <= duty_high <= 1, got {self.duty_low!r}, "
                             f"{self.duty_high!r}")

    @classmethod
    def for_task(cls, name: str) -> GaitObjective:
        """The defaults of task ``name``: a walk; a run may fly and must be fast; turns yaw ≥ 90° in 10 s."""
        if name == "run":
            return cls(flight_target=0.5, duty_low=0.15, target_speed=2.5, min_body_lengths=0.0, max_body_lengths=0.0)
        if name in ("turn-left", "turn-right"):
            rate = 10.0 if name == "turn-left" else -10.0
            return cls(yaw_rate_deg=rate, min_body_lengths=1.5)
        return cls()

    def to_dict(self) -> dict[str, float]:
        """Every field; the jitter's only when its weight is set, so tasks written before the jitter term existed
        keep their form (and the runs their config digest, so they resume)."""
        skip = () if self.jitter_weight else ("jitter_target", "jitter_weight")
        return {f.name: float(getattr(self, f.name)) for f in fields(self) if f.name not in skip}


def _hinge(value: NDArray[np.float64], target: float) -> NDArray[np.float64]:
    return np.maximum(0.0, value - target)


def gait_penalties(objective: GaitObjective, terms: GaitTerms, *, body_length: float,
                   duration: float) -> dict[str, NDArray[np.float64]]:
    """Each hinge's cost in body lengths, name -> shape (W,) (see the module's formula)."""
    o = objective
    forward = terms.forward_distance / body_length
    slip = np.where(np.isfinite(terms.stance_slip), np.minimum(terms.stance_slip, SLIP_CAP), SLIP_CAP)
    duty = terms.duty_factors
    outside = np.maximum(0.0, o.duty_low - duty) + np.maximum(0.0, duty - o.duty_high)
    duty_cost = np.zeros(len(forward))
    for k in range(duty.shape[1]):  # summed foot by foot: a world's cost must not depend on its batch
        duty_cost = duty_cost + outside[:, k]
    yaw_error = np.abs(terms.net_yaw_deg - o.yaw_rate_deg * duration)
    minimum = o.min_body_lengths * duration / 10.0
    speed = forward / duration
    return {
        "slip": o.slip_weight * _hinge(slip, o.slip_target),
        "flight": o.flight_weight * _hinge(1.0 - terms.foot_down_share, o.flight_target),
        "contact": o.contact_weight * _hinge(1.0 - terms.foot_contact_share, o.contact_target),
        "yaw": o.yaw_weight * _hinge(yaw_error, o.yaw_target_deg),
        "heading": o.heading_weight * _hinge(terms.heading_error_deg, o.heading_target_deg),
        "tilt": o.tilt_weight * _hinge(terms.tilt_mean_deg, o.tilt_target_deg),
        "duty": o.duty_weight * duty_cost / max(1, duty.shape[1]),
        "backward": o.backward_weight * _hinge(terms.backward_share, o.backward_target),
        "jitter": o.jitter_weight * _hinge(np.nan_to_num(terms.jitter, nan=0.0), o.jitter_target),
        "distance": o.distance_weight * np.maximum(0.0, minimum - forward),
        "speed": o.speed_weight * np.maximum(0.0, o.target_speed - speed) * duration,
        "lateral": o.lateral_weight * np.abs(terms.lateral_drift) / body_length,
    }


def distance_reward(objective: GaitObjective, forward: NDArray[np.float64], duration: float) -> NDArray[np.float64]:
    """r(d) [body lengths] of forward distances d [body lengths], shape (W,) (see the module)."""
    if objective.max_body_lengths == 0:
        return forward
    cap = objective.max_body_lengths * duration / 10.0
    return np.minimum(forward, cap) + objective.excess_reward * np.maximum(0.0, forward - cap)


def gait_fitness(objective: GaitObjective, terms: GaitTerms, *, body_length: float,
                 duration: float) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
    """(fitness [m], the penalties [body lengths]) of W worlds from their gait terms."""
    penalties = gait_penalties(objective, terms, body_length=body_length, duration=duration)
    total = np.zeros(len(terms.forward_distance))
    for cost in penalties.values():  # added one by one, in a fixed order, whatever the batch size
        total = total + cost
    reward = distance_reward(objective, terms.forward_distance / body_length, duration)
    return body_length * (reward - total), penalties
