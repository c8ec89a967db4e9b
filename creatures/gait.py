"""Gait analysis: how a recorded motion reads as locomotion, measured in the body frame (NumPy only).

:func:`gait_report` turns a :class:`~crawlies.creatures.trajectory.Trajectory` into a frozen
:class:`GaitReport`: travel (heading error, net yaw, straightness, lateral drift, speed, Froude number),
posture (roll, pitch, tilt, bounce), feet (duty factor, stance slip, swing clearance, stride frequency,
phase offsets and the gait's name after Hildebrand), effort and quality (cost of transport, jitter, loop
error). Every metric is a small pure function with its formula and units; docs/gait-metrics.md
collects them with their references. The body frame is :mod:`crawlies.creatures.bodyframe`'s, the
footfalls :mod:`crawlies.creatures.footfall`'s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.bodyframe import checked_frames, euler_angles, fit_rotations, forward_axis, yaw_matrices
from crawlies.creatures.footfall import (
    CONTACT_MARGIN,
    MIN_FOOT_SHARE,
    MIN_PHASE,
    contact_mask,
    debounce,
    duty_factor,
    find_feet,
    foot_contact_share,
    foot_down_share,
    foot_labels,
    name_gait,
    phase_offsets,
    stance_slip,
    stride_frequency,
    swing_clearance,
)
from crawlies.creatures.spec import CreatureSpec
from crawlies.creatures.trajectory import Trajectory

#: Standard gravity [m/s²] (the simulator's).
GRAVITY = 9.81
#: The COM is averaged over this window before its velocity is taken [s]: it removes vibration (the first
#: zero of the moving average's response is at 10 Hz) and passes strides (98 % of a 1 Hz sway).
MOTION_WINDOW = 0.1
#: Frames per second a run is replayed at for its gait metrics: the rate the natural-gait objectives score
#: (:data:`crawlies.kernels.loop_fitness.LOOP_FPS`). Slip speeds are taken frame to frame, so the numbers of
#: a motion depend a little on its frame rate; measuring at one rate everywhere keeps them comparable.
ANALYSIS_FPS = 50.0
#: Below this mean horizontal COM speed [body lengths/s] the body does not travel: ratios to the speed are None.
MIN_TRAVEL_SPEED = 1e-3


# -- travel -------------------------------------------------------------------------------------------------------
def smooth(values: NDArray[np.float64], frames: int) -> NDArray[np.float64]:
    """Centred moving average over ``frames`` (odd) frames along axis 0, the ends extended by point reflection
    (2 x₀ − x_k), so a motion at constant velocity is returned unchanged."""
    x = np.asarray(values, dtype=np.float64)
    half = min(frames // 2, x.shape[0] - 1)
    if half < 1:
        return x.copy()
    head, tail = 2.0 * x[:1] - x[half:0:-1], 2.0 * x[-1:] - x[-2 : -half - 2 : -1]
    padded = np.concatenate([head, x, tail])
    cumulative = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(padded, axis=0)])
    return (cumulative[2 * half + 1 :] - cumulative[: -2 * half - 1]) / (2 * half + 1)


def heading_error(velocity: NDArray[np.float64], heading: NDArray[np.float64]) -> float | None:
    """Speed-weighted angle between the COM's horizontal velocity and the body's forward axis [deg]:
    Σ_t |v_h| ∠(v_h, h) / Σ_t |v_h|, with v_h (F, 3) [m/s] and unit headings h (F, 3); None without motion.
    0°: moving forward; 90°: sideways; 180°: backward."""
    speed = np.linalg.norm(velocity, axis=1)
    if speed.sum() <= 0:
        return None
    cosine = np.einsum("fk,fk->f", velocity, heading) / np.maximum(speed, 1e-300)
    return float(np.degrees((speed * np.arccos(np.clip(cosine, -1.0, 1.0))).sum() / speed.sum()))


def path_length(points: NDArray[np.float64]) -> float:
    """Length of a polyline, L = Σ_t |c(t+1) − c(t)| [m]; points (F, 3) [m]."""
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def straightness(points: NDArray[np.float64]) -> float | None:
    """Straightness index D / L (Batschelet 1981; Benhamou 2004): net displacement over path length [-],
    1 for a straight path; None when the path has no length."""
    length = path_length(points)
    return float(np.linalg.norm(points[-1] - points[0]) / length) if length > 1e-12 else None


def axis_distance(velocity: NDArray[np.float64], axis: NDArray[np.float64], dt: float) -> float:
    """Distance travelled along a moving body axis, ∫ v_h · a dt [m] (trapezoidal); v_h, a: (F, 3)."""
    return float(np.trapezoid(np.einsum("fk,fk->f", velocity, axis), dx=dt))


def froude_number(speed: float, leg_length: float) -> float | None:
    """Fr = v² / (g · l) (Alexander 1989) for speed v [m/s] and leg length l [m] [-]; None without legs."""
    return speed**2 / (GRAVITY * leg_length) if leg_length > 0 else None


def angle_stats(angles: NDArray[np.float64]) -> tuple[float, float]:
    """Mean and largest |angle| [deg] of angles [rad]."""
    a = np.degrees(np.abs(angles))
    return float(a.mean()), float(a.max())


def vertical_bounce(com_height: NDArray[np.float64]) -> float:
    """RMS deviation of the COM's height from its mean, √(mean (y − ȳ)²) [m]."""
    return float(np.std(com_height))


# -- effort and quality -------------------------------------------------------------------------------------------
def cost_of_transport(work: float | None, mass: float, distance: float) -> float | None:
    """Cost of transport W / (m · g · d) (Tucker 1975, with mechanical work): actuator work W = ∫ Σ |F · v| dt [J]
    (work done and absorbed both count) per weight m·g [N] and distance d [m] [-]; None when the work is unknown
    or nothing travelled."""
    if work is None or not math.isfinite(work) or distance <= 0:
        return None
    return float(work) / (mass * GRAVITY * distance)


def jitter(velocities: NDArray[np.float64], masses: NDArray[np.float64], dt: float, stride: float) -> float | None:
    """Share of the motion energy above twice the stride frequency [-].

    E(f) = Σ_i m_i |V_i(f)|², V_i the spectrum of node i's velocity (F, N, 3) [m/s] less its mean, Hann
    windowed; jitter = Σ_{f > 2 f_stride} E / Σ_{f > 0} E. None when nothing moves.
    """
    v = np.asarray(velocities, dtype=np.float64)
    v = (v - v.mean(axis=0)) * np.hanning(v.shape[0])[:, None, None]
    energy = np.einsum("n,fnk->f", masses, np.abs(np.fft.rfft(v, axis=0)) ** 2)
    frequency = np.fft.rfftfreq(v.shape[0], dt)
    total = energy[frequency > 0].sum()
    return float(energy[frequency > 2.0 * stride].sum() / total) if total > 0 else None


# -- the report ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FootReport:
    """One foot's numbers.

    Attributes:
        node: Node index.
        label: Limb label (LF, LH, RF, RH; L1…, R1…; fore, hind) when the layout has one, else the node's name
            or ``node <index>``.
        duty_factor: Share of the frames in stance [-].
        stance_slip: Mean horizontal speed in stance over the COM's mean horizontal speed [-] (None: no travel).
        slip_speed: Mean horizontal speed in stance [m/s].
        clearance: Median peak height above ground over complete swing phases [m] (None: no complete swing).
        phase: Stance lag behind the reference foot (left hind, else the first), share of a stride [-].
        steps: Touchdowns (swing → stance transitions).
    """

    node: int
    label: str
    duty_factor: float
    stance_slip: float | None
    slip_speed: float | None
    clearance: float | None
    phase: float | None
    steps: int


@dataclass(frozen=True, eq=False)
class GaitSeries:
    """The per-frame data the plots draw.

    Attributes:
        times: Frame times [s], shape (F,).
        com: Centre of mass [m], shape (F, 3).
        heading: The body's horizontal forward axis (unit), shape (F, 3).
        stance: Stance (debounced contact) of each foot, shape (F, K), in :attr:`GaitReport.feet` order.
        labels: The feet's labels, length K.
    """

    times: NDArray[np.float64]
    com: NDArray[np.float64]
    heading: NDArray[np.float64]
    stance: NDArray[np.bool_]
    labels: tuple[str, ...]


@dataclass(frozen=True)
class GaitReport:
    """The gait metrics of one trajectory (formulas: the functions of :mod:`crawlies.creatures.gait` and
    docs/gait-metrics.md). None where a metric does not apply (yaw, roll and lateral drift of a 2D creature)
    or cannot be measured (ratios to a speed of 0, cost of transport without recorded work).

    Attributes:
        creature, dims: The creature's name and dimension.
        duration: Analysed time [s]; body_length [m] the unit of ``body_lengths``.
        forward: The body's forward axis at rest (unit, horizontal).
        mean_speed: Horizontal COM path length over the duration [m/s].
        distance, path_length: Net horizontal COM displacement and horizontal COM path length [m].
        forward_distance, lateral_drift: Travel along the body's forward and right axes, ∫ v_h · axis dt [m].
        body_lengths: ``forward_distance`` in body lengths.
        heading_error_deg: Speed-weighted angle between the COM velocity and the forward axis [deg].
        net_yaw_deg: Yaw turned from the first frame to the last [deg] (positive: left).
        straightness: distance / path_length [-].
        froude: Froude number v² / (g l) [-] with leg length ``leg_length`` [m].
        roll_*_deg, pitch_*_deg, tilt_*_deg: Mean and largest |angle| [deg]; tilt is the body's up axis from
            the vertical (roll and pitch together).
        bounce: RMS vertical COM motion [m].
        feet: Per foot. gait: The gait's name. stride_frequency: [Hz].
        stance_slip: Stance-weighted mean of the feet's slip [-].
        foot_contact_share: Share of ground contacts made by feet [-]; foot_down_share: of frames with a foot
            down [-].
        work: Actuator work ∫ Σ |F · v| dt [J]; cost_of_transport [-]; jitter: motion energy share above twice the
            stride frequency [-].
        loop_error: RMS seam mismatch of the most periodic window in body lengths, with its ``loop_period``
            [s] and whether it is ``loop_periodic`` (:func:`crawlies.creatures.loop.find_loop`).
        series: The per-frame data the plots draw (not in :meth:`to_dict`).
    """

    creature: str
    dims: int
    duration: float
    body_length: float
    forward: tuple[float, float, float]
    mean_speed: float
    distance: float
    path_length: float
    forward_distance: float
    lateral_drift: float | None
    body_lengths: float
    heading_error_deg: float | None
    net_yaw_deg: float | None
    straightness: float | None
    froude: float | None
    leg_length: float
    roll_mean_deg: float | None
    roll_max_deg: float | None
    pitch_mean_deg: float
    pitch_max_deg: float
    tilt_mean_deg: float
    tilt_max_deg: float
    bounce: float
    feet: tuple[FootReport, ...]
    gait: str
    stride_frequency: float | None
    stance_slip: float | None
    foot_contact_share: float
    foot_down_share: float
    work: float | None
    cost_of_transport: float | None
    jitter: float | None
    loop_error: float | None
    loop_period: float | None
    loop_periodic: bool | None
    series: GaitSeries = field(repr=False, compare=False)

    def to_dict(self) -> dict:
        """JSON-ready form (no series); a non-finite number becomes None (strict JSON)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("series", "feet")}
        out["forward"] = list(self.forward)
        out["feet"] = [{f.name: getattr(foot, f.name) for f in fields(foot)} for foot in self.feet]
        return _finite_or_none(out)

    def to_markdown(self) -> str:
        """A Markdown summary: the metrics with the issue's natural-walk targets, then a table of the feet."""
        return _markdown(self)


def _finite_or_none(value):
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite_or_none(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# -- assembling the report ----------------------------------------------------------------------------------------
def gait_report(
    traj: Trajectory,
    *,
    forward: Sequence[float] | None = None,
    feet: Sequence[int] | None = None,
    settle: float = 0.0,
    work: float | None = None,
    controller_period: float | None = None,
    contact_margin: float = CONTACT_MARGIN,
    min_foot_share: float = MIN_FOOT_SHARE,
) -> GaitReport:
    """Measure the gait of a recorded motion (see the module and docs/gait-metrics.md).

    Args:
        traj: A recorded rollout with its creature and uniformly spaced frames.
        forward: The body's forward axis at rest, a horizontal vector (±x for a 2D creature); default the
            creature's own (``forward`` of its spec, where it declares one), else +x.
        feet: Node indices of the feet; default the nodes in contact in ≥ ``min_foot_share`` of the frames, of
            those the rest pose stands on where it stands on any of them.
        settle: Ignore the first ``settle`` seconds (the transient from rest) [s].
        work: Positive actuator work over the analysed frames [J]; default ``traj.metadata["work"]`` when the
            whole trajectory is analysed (``settle`` 0). Without it the cost of transport is None.
        controller_period: The controller's period [s], for the loop search.
        contact_margin: A node is in contact when its height minus its radius is below this [m].
        min_foot_share: Share of the frames a node must be in contact to be a foot [-].

    Raises:
        ValueError: (one line) the trajectory has no creature, failed, is malformed or not uniformly spaced,
            ``forward`` or ``feet`` is invalid, or no node is a foot.
    """
    traj, spec = _analysed(traj, settle)
    times, positions = checked_frames(traj)
    dt = float(times[1] - times[0])
    axis = forward_axis(forward if forward is not None else getattr(spec, "forward", None), dims=spec.dims)
    frame = _body_frame(spec, positions, axis)
    travel = _travel(spec, times, frame)
    radii = np.array([n.radius for n in spec.nodes])
    contact = contact_mask(positions, radii, margin=contact_margin)
    nodes = _choose_feet(spec, contact, feet, min_foot_share, contact_margin)
    moving = travel["mean_speed"] >= MIN_TRAVEL_SPEED * spec.body_length
    footing, stance, labels = _footing(spec, times, positions, contact[:, nodes], nodes, axis,
                                       travel["mean_speed"] if moving else 0.0)
    if not moving:
        travel["heading_error_deg"] = None
    rest = spec.rest_positions
    leg_length = float(spec.rest_com[1] - np.mean(rest[nodes, 1] - radii[nodes]))
    recorded = traj.metadata.get("work")
    if work is None and settle == 0.0 and isinstance(recorded, (int, float)) and not isinstance(recorded, bool):
        work = float(recorded)
    frequency = footing["stride_frequency"]
    velocities = np.gradient(positions, dt, axis=0)
    loop_error, loop_period, loop_periodic = _loop(traj, controller_period)
    return GaitReport(
        creature=spec.name, dims=spec.dims, duration=float(times[-1] - times[0]), body_length=spec.body_length,
        forward=(float(axis[0]), float(axis[1]), float(axis[2])), **travel,
        froude=froude_number(travel["mean_speed"], leg_length), leg_length=leg_length,
        **_posture(spec, frame), **footing,
        foot_contact_share=foot_contact_share(contact, nodes), foot_down_share=foot_down_share(contact, nodes),
        work=work, cost_of_transport=cost_of_transport(work, spec.total_mass, travel["path_length"]),
        jitter=jitter(velocities, spec.masses, dt, frequency) if frequency else None,
        loop_error=loop_error, loop_period=loop_period, loop_periodic=loop_periodic,
        series=GaitSeries(times, frame.com, frame.heading, stance, labels),
    )


def _analysed(traj: Trajectory, settle: float) -> tuple[Trajectory, CreatureSpec]:
    """``traj`` from ``settle`` seconds on and its creature, checked: frames that can be used, uniform spacing."""
    spec = traj.creature
    if spec is None:
        raise ValueError("trajectory: no creature: gait analysis needs its masses, rest pose and contact radii "
                         "(record or save the trajectory with its creature)")
    times, _ = checked_frames(traj)
    step = np.diff(times)
    name = spec.name
    if np.ptp(step) > 0.01 * step.mean():
        raise ValueError(f"{name}: times: expected uniform frame spacing, got steps from {step.min()} to "
                         f"{step.max()} s")
    if not (isinstance(settle, (int, float)) and math.isfinite(settle) and 0.0 <= settle < times[-1] - times[0]):
        raise ValueError(f"{name}: settle: expected 0 <= settle < {times[-1] - times[0]:.3f} s, got {settle!r}")
    first = int(np.searchsorted(times, times[0] + settle - 1e-9 * step.mean()))
    if first == 0:
        return traj, spec
    if len(times) - first < 3:
        raise ValueError(f"{name}: settle: {settle} s leaves fewer than 3 frames to analyse")
    cut = {k: getattr(traj, k)[first:] for k in ("times", "positions", "muscle_length", "muscle_command", "claw_grip")}
    channels = None if traj.channel_command is None else traj.channel_command[first:]
    return replace(traj, **cut, channel_command=channels), spec


@dataclass(frozen=True, eq=False)
class _Frame:
    """The body frame per frame: COM [m] (F, 3), rotation (F, 3, 3), yaw/pitch/roll [rad] (F,), and the
    horizontal forward (heading) and right axes (F, 3)."""

    com: NDArray[np.float64]
    rotation: NDArray[np.float64]
    yaw: NDArray[np.float64]
    pitch: NDArray[np.float64]
    roll: NDArray[np.float64]
    heading: NDArray[np.float64]
    right: NDArray[np.float64]


def _body_frame(spec, positions: NDArray[np.float64], forward: NDArray[np.float64]) -> _Frame:
    planar = spec.dims == 2
    com, rotation = fit_rotations(positions, spec.rest_positions, spec.masses, planar=planar)
    yaw, pitch, roll = euler_angles(rotation, forward, planar=planar)
    turn = yaw_matrices(yaw)
    right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    return _Frame(com, rotation, yaw, pitch, roll, turn @ forward, turn @ right)


def _travel(spec, times: NDArray[np.float64], frame: _Frame) -> dict:
    """The travel metrics, from the COM averaged over :data:`MOTION_WINDOW`."""
    dt = float(times[1] - times[0])
    planar = spec.dims == 2
    com = smooth(frame.com, 2 * round(MOTION_WINDOW / (2.0 * dt)) + 1) * np.array([1.0, 0.0, 1.0])
    velocity = np.gradient(com, dt, axis=0)
    length = path_length(com)
    forward_distance = axis_distance(velocity, frame.heading, dt)
    return {
        "mean_speed": length / float(times[-1] - times[0]),
        "distance": float(np.linalg.norm(com[-1] - com[0])),
        "path_length": length,
        "forward_distance": forward_distance,
        "lateral_drift": None if planar else axis_distance(velocity, frame.right, dt),
        "body_lengths": forward_distance / spec.body_length,
        "heading_error_deg": heading_error(velocity, frame.heading),
        "net_yaw_deg": None if planar else float(np.degrees(frame.yaw[-1] - frame.yaw[0])),
        "straightness": straightness(com),
    }


def _posture(spec, frame: _Frame) -> dict:
    """Roll, pitch and tilt (the body's up axis R e_y from the vertical) [deg], and the COM's bounce [m]."""
    roll = (None, None) if spec.dims == 2 else angle_stats(frame.roll)
    pitch = angle_stats(frame.pitch)
    up = frame.rotation[:, :, 1]
    tilt = angle_stats(np.arctan2(np.hypot(up[:, 0], up[:, 2]), up[:, 1]))
    return {"roll_mean_deg": roll[0], "roll_max_deg": roll[1], "pitch_mean_deg": pitch[0], "pitch_max_deg": pitch[1],
            "tilt_mean_deg": tilt[0], "tilt_max_deg": tilt[1], "bounce": vertical_bounce(frame.com[:, 1])}


def _choose_feet(spec, contact: NDArray[np.bool_], feet: Sequence[int] | None, min_share: float,
                 margin: float) -> NDArray[np.intp]:
    """The feet's node indices: ``feet`` checked, else the nodes in contact in ≥ ``min_share`` of the frames that
    the rest pose stands on (any such node, if none it stands on is); one-line ValueError if none."""
    n = spec.node_count
    if not (math.isfinite(margin) and 0.0 < min_share <= 1.0):
        raise ValueError(f"{spec.name}: contact_margin, min_foot_share: expected a finite margin [m] and a share in "
                         f"(0, 1], got {margin!r}, {min_share!r}")
    if feet is not None:
        chosen = list(feet)
        if not chosen or any(isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < n
                             for k in chosen) or len(set(chosen)) != len(chosen):
            raise ValueError(f"{spec.name}: feet: expected distinct node indices in [0, {n - 1}], got {feet!r}")
        return np.array(sorted(chosen), dtype=np.intp)
    found = find_feet(contact, min_share=min_share)
    # A knee or belly that drags is not a foot: where the rest pose stands on some nodes, only they are feet,
    # so the other nodes' contacts count against foot_contact_share (unless none of them is down that often).
    standing = spec.rest_positions[:, 1] - np.array([node.radius for node in spec.nodes]) < margin
    if standing[found].any():
        found = found[standing[found]]
    if found.size == 0:
        share = contact.mean(axis=0)
        k = int(np.argmax(share))
        raise ValueError(f"{spec.name}: no feet: no node is within {margin:g} m of the ground in {min_share:.0%} of "
                         f"the frames or more (the most, node {k}, in {share[k]:.0%}); gait analysis needs contact")
    return found


def _footing(spec, times, positions, contact: NDArray[np.bool_], nodes: NDArray[np.intp], forward: NDArray[np.float64],
             com_speed: float):
    """(the feet's report fields, stance (F, K), labels) from the feet's contact (F, K): see
    :mod:`crawlies.creatures.footfall`; ratios to ``com_speed`` [m/s] are None when it is 0."""
    dt = float(times[1] - times[0])
    radii = np.array([spec.nodes[k].radius for k in nodes])
    stance = debounce(contact, max(1, round(MIN_PHASE / dt)))
    slip_speed, slip = stance_slip(positions[:, nodes], stance, dt, com_speed)
    clearance = swing_clearance(positions[:, nodes, 1] - radii, stance)
    duty = duty_factor(stance)
    labels = _labels(spec, nodes, forward)
    frequency = stride_frequency(stance, times)
    reference = labels.index("LH") if "LH" in labels else 0
    phases = phase_offsets(stance, times, frequency, reference=reference) if frequency else np.full(len(nodes), np.nan)
    steps = np.count_nonzero(np.diff(stance.astype(np.int8), axis=0) == 1, axis=0)
    intervals = (stance[1:] & stance[:-1]).sum(axis=0)
    weighted = np.nansum(slip_speed * intervals) / intervals.sum() if intervals.sum() else math.nan
    overall = _opt(weighted / com_speed) if com_speed > 0 else None
    reports = tuple(
        FootReport(int(node), labels[k], float(duty[k]), _opt(slip[k]), _opt(slip_speed[k]), _opt(clearance[k]),
                   _opt(phases[k]), int(steps[k]))
        for k, node in enumerate(nodes))
    gait = name_gait(dict(zip(labels, phases, strict=True)), float(duty.mean())) if frequency else "no steps"
    return {"feet": reports, "gait": gait, "stride_frequency": frequency, "stance_slip": overall}, stance, labels


def _labels(spec, nodes: NDArray[np.intp], forward: NDArray[np.float64]) -> tuple[str, ...]:
    """Limb labels from the rest pose (:func:`~crawlies.creatures.footfall.foot_labels`), else node names."""
    offsets = spec.rest_positions[nodes] - spec.rest_com
    right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    labels = foot_labels(np.stack([offsets @ forward, offsets @ right], axis=1), dims=spec.dims)
    return labels or tuple(spec.nodes[k].name or f"node {k}" for k in nodes)


def _loop(traj: Trajectory, controller_period: float | None) -> tuple[float | None, float | None, bool | None]:
    """Loop error [body lengths], period [s] and periodicity of the most periodic window; None if too short."""
    # The loop finder is NumPy-only; DESIGN §1 puts it in creatures/ beside the root frame it already imports
    # from here, so until it moves this import is lazy and crosses into render/ only at call time.
    from crawlies.creatures.loop import find_loop

    try:
        window = find_loop(traj, controller_period=controller_period)
    except ValueError:
        return None, None, None
    return _opt(window.loop_error), window.period, window.periodic


def _opt(value) -> float | None:
    """A finite float, or None."""
    return float(value) if value is not None and math.isfinite(value) else None


# -- Markdown -----------------------------------------------------------------------------------------------------
def _num(value: float | None, spec: str, unit: str = "") -> str:
    return "n/a" if value is None else f"{value:{spec}}{unit}"


def _metric_rows(r: GaitReport) -> list[tuple[str, str, str, bool | None]]:
    """(metric, value, the natural walk's target of issue 36, met) rows; targets scaled to 10 s where per 10 s."""
    per10 = 10.0 / r.duration
    duties = [f.duty_factor for f in r.feet]

    def check(value, ok):
        return None if value is None else bool(ok(value))

    return [
        ("mean speed", f"{r.mean_speed:.3f} m/s ({r.mean_speed / r.body_length:.2f} body lengths/s)", "", None),
        ("forward distance", f"{r.forward_distance:.3f} m ({r.body_lengths:.2f} body lengths)",
         ">= 3 body lengths / 10 s", r.body_lengths * per10 >= 3.0),
        ("lateral drift", _num(r.lateral_drift, ".3f", " m"), "", None),
        ("net displacement / path", f"{r.distance:.3f} m / {r.path_length:.3f} m", "", None),
        ("straightness", _num(r.straightness, ".3f"), ">= 0.9", check(r.straightness, lambda v: v >= 0.9)),
        ("heading error", _num(r.heading_error_deg, ".1f", "°"), "<= 15°",
         check(r.heading_error_deg, lambda v: v <= 15.0)),
        ("net yaw", _num(r.net_yaw_deg, "+.1f", "°"), "<= 20° / 10 s",
         check(r.net_yaw_deg, lambda v: abs(v) * per10 <= 20.0)),
        ("Froude number", _num(r.froude, ".3f"), "", None),
        ("roll mean / max", f"{_num(r.roll_mean_deg, '.1f', '°')} / {_num(r.roll_max_deg, '.1f', '°')}", "", None),
        ("pitch mean / max", f"{r.pitch_mean_deg:.1f}° / {r.pitch_max_deg:.1f}°", "", None),
        ("tilt mean / max", f"{r.tilt_mean_deg:.1f}° / {r.tilt_max_deg:.1f}°", "mean <= 10°", r.tilt_mean_deg <= 10.0),
        ("COM bounce (RMS)", f"{r.bounce:.4f} m", "", None),
        ("gait", r.gait, "", None),
        ("stride frequency", _num(r.stride_frequency, ".2f", " Hz"), "", None),
        ("stance slip", _num(r.stance_slip, ".3f"), "<= 0.15", check(r.stance_slip, lambda v: v <= 0.15)),
        ("duty factors", ", ".join(f"{d:.2f}" for d in duties), "each 0.3-0.8",
         all(0.3 <= d <= 0.8 for d in duties)),
        ("contacts by feet", f"{100 * r.foot_contact_share:.1f} %", ">= 90 %", r.foot_contact_share >= 0.9),
        ("frames with a foot down", f"{100 * r.foot_down_share:.1f} %", ">= 90 %", r.foot_down_share >= 0.9),
        ("loop error", _num(None if r.loop_error is None else 100 * r.loop_error, ".2f", " % of body length")
         + ("" if r.loop_periodic in (None, True) else " (not periodic)"), "<= 1 %",
         check(r.loop_error, lambda v: v <= 0.01)),
        ("cost of transport", _num(r.cost_of_transport, ".3f"), "", None),
        ("jitter (energy > 2 x stride)", _num(None if r.jitter is None else 100 * r.jitter, ".1f", " %"), "", None),
    ]


def _markdown(r: GaitReport) -> str:
    lines = [f"## {r.creature}: {r.gait} ({r.duration:.2f} s, forward {tuple(round(c, 3) for c in r.forward)})", "",
             "| metric | value | target (natural walk) | met |", "|---|---|---|---|"]
    for name, value, target, met in _metric_rows(r):
        lines.append(f"| {name} | {value} | {target} | {'' if met is None else 'yes' if met else 'no'} |")
    lines += ["", "| foot | node | duty factor | stance slip | slip speed [m/s] | clearance [m] | phase | steps |",
              "|---|---|---|---|---|---|---|---|"]
    for f in r.feet:
        lines.append(f"| {f.label} | {f.node} | {f.duty_factor:.2f} | {_num(f.stance_slip, '.2f')} | "
                     f"{_num(f.slip_speed, '.3f')} | {_num(f.clearance, '.3f')} | {_num(f.phase, '.2f')} | {f.steps} |")
    return "\n".join(lines) + "\n"
