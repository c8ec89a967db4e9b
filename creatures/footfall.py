"""Footfalls: which nodes are feet, when they are on the ground, how they slip, lift and keep time (NumPy only).

The ground is the plane y = 0 (terrains are not recorded in a trajectory). A node is *in contact* in a
frame when its height minus its contact radius is below a margin; *feet* are the nodes in contact in a
meaningful share of the frames. *Stance* is a foot's contact with chatter shorter than
:data:`MIN_PHASE` removed. Duty factors, phase offsets and gait names follow Hildebrand (1965, 1989);
stance slip is foot skating in the sense of Kovar et al. (2002). See docs/gait-metrics.md.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

#: A node whose height minus its contact radius is below this is in contact [m]: the penalty contact lets a
#: loaded node sink a few mm, and a resting one sits at 0.
CONTACT_MARGIN = 0.005
#: A node in contact in at least this share of the frames is a foot [-].
MIN_FOOT_SHARE = 0.1
#: Stance and swing phases shorter than this are contact chatter, not steps [s].
MIN_PHASE = 0.03
#: Phase offsets within this share of a stride of a pattern's match it [-] (Hildebrand's classes are 0.1 wide).
PHASE_TOLERANCE = 0.1
#: Strides are searched up to this frequency [Hz].
MAX_STRIDE_FREQUENCY = 10.0


# -- contacts and feet ------------------------------------------------------------------------------------------
def contact_mask(positions: NDArray[np.float64], radii: NDArray[np.float64], *, margin: float) -> NDArray[np.bool_]:
    """In contact: y_i(t) − r_i < ``margin`` [m]; positions (F, N, 3) [m], radii (N,) [m] → shape (F, N)."""
    return np.asarray(positions)[..., 1] - np.asarray(radii)[None, :] < margin


def find_feet(contact: NDArray[np.bool_], *, min_share: float) -> NDArray[np.intp]:
    """Indices of the nodes in contact in at least ``min_share`` of the frames, shape (K,)."""
    return np.flatnonzero(np.asarray(contact).mean(axis=0) >= min_share)


def true_runs(mask: NDArray[np.bool_]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Starts and (exclusive) stops of the runs of True in a 1D mask."""
    edges = np.diff(np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def debounce(stance: NDArray[np.bool_], min_frames: int) -> NDArray[np.bool_]:
    """Stance (F, K) with swing gaps, then stance blips, shorter than ``min_frames`` frames removed."""
    out = np.array(stance, dtype=bool)
    for k in range(out.shape[1]):
        for value in (False, True):
            starts, stops = true_runs(out[:, k] == value)
            for a, b in zip(starts, stops, strict=True):
                if b - a < min_frames and a > 0 and b < out.shape[0]:
                    out[a:b, k] = not value
    return out


def duty_factor(stance: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Share of the stride a foot is on the ground (Hildebrand 1965): β = stance frames / frames [-], shape (K,)."""
    return np.asarray(stance, dtype=np.float64).mean(axis=0)


def foot_contact_share(contact: NDArray[np.bool_], feet: NDArray[np.intp]) -> float:
    """Share of the ground contacts (node-frames in contact) made by feet [-]; 1 when nothing else touches."""
    total = int(np.count_nonzero(contact))
    return float(np.count_nonzero(contact[:, feet]) / total) if total else 1.0


def foot_down_share(contact: NDArray[np.bool_], feet: NDArray[np.intp]) -> float:
    """Share of the frames with at least one foot in contact [-] (1 − the flight share)."""
    return float(np.any(contact[:, feet], axis=1).mean())


# -- feet: slip, clearance, stride, phases --------------------------------------------------------------------
def stance_slip(
    foot_positions: NDArray[np.float64], stance: NDArray[np.bool_], dt: float, com_speed: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Foot skating (after Kovar et al. 2002): horizontal foot speed while in contact.

    Per foot k: s_k = mean over frame intervals with both ends in stance of |Δx_k,h| / Δt [m/s], and
    s_k / v̄ [-] with v̄ the COM's mean horizontal speed (NaN when v̄ is 0 or the foot never stays in stance
    for two frames). 0: planted; 1: sliding with the body.

    Args:
        foot_positions: Foot positions [m], shape (F, K, 3).
        stance: Stance frames, shape (F, K).
        dt: Frame spacing [s].
        com_speed: v̄ [m/s].

    Returns:
        (s_k [m/s], s_k / v̄ [-]), each shape (K,).
    """
    speed = np.linalg.norm(np.diff(foot_positions, axis=0)[..., ::2], axis=-1) / dt
    planted = stance[1:] & stance[:-1]
    count = planted.sum(axis=0)
    mean = np.where(count > 0, (speed * planted).sum(axis=0) / np.maximum(count, 1), np.nan)
    return mean, mean / com_speed if com_speed > 0 else np.full_like(mean, np.nan)


def swing_clearance(height: NDArray[np.float64], stance: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Per foot: median over its complete swing phases of the peak height above ground, y − r [m], shape (K,).

    A swing phase is a run of non-stance frames with stance before and after it; NaN when a foot has none.
    """
    out = np.full(stance.shape[1], np.nan)
    for k in range(stance.shape[1]):
        starts, stops = true_runs(~stance[:, k])
        peaks = [height[a:b, k].max() for a, b in zip(starts, stops, strict=True) if a > 0 and b < stance.shape[0]]
        if peaks:
            out[k] = float(np.median(peaks))
    return out


def _fundamental(stance: NDArray[np.float64], times: NDArray[np.float64], frequency: NDArray[np.float64]):
    """C_k(f) = Σ_t (s_k(t) − s̄_k) e^{−2πi f t}, shape (len(f), K)."""
    centred = stance - stance.mean(axis=0)
    return np.exp(-2j * np.pi * np.outer(frequency, times - times[0])) @ centred


def stride_frequency(stance: NDArray[np.bool_], times: NDArray[np.float64]) -> float | None:
    """The stride frequency [Hz]: argmax over f of Σ_k |C_k(f)|² (the feet's stance spectra, see
    :func:`_fundamental`), for f from 2 / duration (two strides at least) to :data:`MAX_STRIDE_FREQUENCY`
    or a quarter of the frame rate, refined by a parabola through the peak. None when no foot lifts.
    """
    s = np.asarray(stance, dtype=np.float64)
    duration = float(times[-1] - times[0])
    high = min(MAX_STRIDE_FREQUENCY, 0.25 / float(np.mean(np.diff(times))))
    if not np.any(s.std(axis=0) > 0) or high <= 2.0 / duration:
        return None
    step = 1.0 / (8.0 * duration)
    grid = np.arange(2.0 / duration, high + step, step)
    power = (np.abs(_fundamental(s, times, grid)) ** 2).sum(axis=1)
    k = int(np.argmax(power))
    if 0 < k < len(grid) - 1:
        a, b, c = power[k - 1], power[k], power[k + 1]
        shift = 0.5 * (a - c) / (a - 2.0 * b + c) if a - 2.0 * b + c < 0 else 0.0
        return float(grid[k] + shift * step)
    return float(grid[k])


def phase_offsets(
    stance: NDArray[np.bool_], times: NDArray[np.float64], frequency: float, *, reference: int = 0
) -> NDArray[np.float64]:
    """Each foot's stance lag behind the ``reference`` foot, as a share of the stride in [0, 1) [-], shape (K,).

    φ_k = (arg C_ref(f) − arg C_k(f)) / 2π mod 1 at the stride frequency f (C of :func:`_fundamental`): the
    offset of the stance centres, which for equal duty factors is the footfall offset of Hildebrand's gait
    formulas. NaN for a foot whose stance does not follow the stride (|C_k| below a quarter of a square
    wave's with its duty factor β, F·sin(πβ)/π); when the reference foot is such a foot, the first foot that
    follows the stride is the reference.
    """
    s = np.asarray(stance, dtype=np.float64)
    c = _fundamental(s, times, np.array([frequency]))[0]
    expected = s.shape[0] * np.sin(np.pi * s.mean(axis=0)) / np.pi
    follows = np.abs(c) >= 0.25 * np.maximum(expected, 1e-12)
    if not follows[reference] and follows.any():
        reference = int(np.argmax(follows))
    lag = np.mod((np.angle(c[reference]) - np.angle(c)) / (2.0 * np.pi), 1.0)
    lag = np.where(np.isclose(lag, 1.0, rtol=0.0, atol=1e-9), 0.0, lag)
    return np.where(follows, lag, np.nan)


# -- gait names ---------------------------------------------------------------------------------------------------
def foot_labels(offsets: NDArray[np.float64], *, dims: int) -> tuple[str, ...] | None:
    """Limb labels of feet from their rest offsets from the COM in body axes (forward, lateral) [m], shape (K, 2).

    3D, with as many feet right (lateral > 0) as left: four are LF, LH, RF, RH (fore, hind), more are L1…Ln,
    R1…Rn front to back. 2D: ``fore``/``hind`` for two, 1…K front to back otherwise. None for other layouts.
    """
    count = len(offsets)
    order = np.argsort(-offsets[:, 0], kind="stable")
    labels = [""] * count
    if dims == 2:
        names = ("fore", "hind") if count == 2 else tuple(str(k + 1) for k in range(count))
        for rank, k in enumerate(order):
            labels[k] = names[rank]
        return tuple(labels)
    left, right = [k for k in order if offsets[k, 1] < 0], [k for k in order if offsets[k, 1] > 0]
    if count < 2 or len(left) != len(right) or len(left) + len(right) != count:
        return None
    for side, members in (("L", left), ("R", right)):
        for rank, k in enumerate(members):
            labels[k] = side + (("F", "H")[rank] if count == 4 else str(rank + 1))
    return tuple(labels)


def _near(offset: float, target: float) -> bool:
    """Whether the phase ``offset`` is within :data:`PHASE_TOLERANCE` of ``target`` (mod 1)."""
    return abs((offset - target + 0.5) % 1.0 - 0.5) <= PHASE_TOLERANCE


def name_gait(phases: dict[str, float], duty: float) -> str:
    """The gait's name from the feet's phases (by label, [0, 1)) and their mean duty factor β (Hildebrand 1965,
    1989): all in phase: pronk (hop for ≤ 2 feet); two feet half a stride apart: walk (β ≥ 0.5) or run;
    four feet with left–right pairs half a stride apart (symmetrical): trot (fore half a stride after the
    hind on the same side), pace (with it), else walk; with both pairs in phase: bound; with neither pair
    half a stride apart: gallop; six feet in two alternating tripods: tripod; otherwise irregular.
    """
    values = list(phases.values())
    if not values or any(not math.isfinite(v) for v in values):
        return "irregular"
    if all(_near(v - values[0], 0.0) for v in values):
        return "pronk" if len(values) > 2 else "hop"
    if len(values) == 2:
        return ("walk" if duty >= 0.5 else "run") if _near(values[1] - values[0], 0.5) else "irregular"
    if set(phases) == {"LF", "LH", "RF", "RH"}:
        hind, fore = phases["RH"] - phases["LH"], phases["RF"] - phases["LF"]
        if _near(hind, 0.5) and _near(fore, 0.5):
            lateral = phases["LF"] - phases["LH"]
            return "trot" if _near(lateral, 0.5) else "pace" if _near(lateral, 0.0) else "walk"
        if _near(hind, 0.0) and _near(fore, 0.0):
            return "bound"
        return "gallop" if not (_near(hind, 0.5) or _near(fore, 0.5)) else "irregular"
    if set(phases) == {"L1", "L2", "L3", "R1", "R2", "R3"}:
        first, second = ("L1", "R2", "L3"), ("R1", "L2", "R3")
        together = all(_near(phases[a] - phases[first[0]], 0.0) for a in first) and all(
            _near(phases[a] - phases[second[0]], 0.0) for a in second)
        return "tripod" if together and _near(phases["R1"] - phases["L1"], 0.5) else "irregular"
    return "irregular"
