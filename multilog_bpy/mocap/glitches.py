"""Mocap glitches: jumps and flips of a tracked body beyond what a body can do.

A marker swap flips a rigid body by ~180 deg for a moment, a mis-labelled marker makes it jump; both come
back as confident, valid samples. Between two consecutive valid samples ``i -> i+1`` (``dt`` apart) a
**jump** is a step whose

* speed ``|p_{i+1} - p_i| / dt`` exceeds ``max_speed_mm_s``, or
* angular rate ``angle(R_i^T R_{i+1}) / dt`` exceeds ``max_angular_rate_deg_s``, or
* acceleration exceeds ``max_accel_mm_s2`` on **both** sides: ``|v_step - v_before|`` and
  ``|v_after - v_step|`` over the mean of the two steps' ``dt`` (a position step is a velocity spike there
  and back; a body that stops hard changes its velocity once and is no jump). These are second differences
  of consecutive samples: white position noise of sigma mm contributes about ``2.4 sigma rate^2`` (the demo
  studio, 120 Hz, ~0.3 mm: up to ~55 000 mm/s^2); raise the limit for noisy or fast exports.

Jumps cut the valid samples into runs. A run other than the longest that lasts at most ``max_glitch_s``,
with a jump on each side (not at the trajectory's ends), is an **excursion** when the body before and after it
is consistent with itself across the run (speed and angular rate within the limits over the whole run): the
run is the glitch (a flip for a second, a marker swapped and back). Every other jump is a glitch of its own
step (which side of it is right the mocap alone cannot tell). A glitch is an interval of mocap time, from
the last good sample before it to the first good sample after it; every instant inside it (interpolated
from a glitch sample or across a jump) is affected. Only the tracked objects' bodies are checked (the
board is photographed held still, its pose is checked by the calibration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..session import (
    DEFAULT_MAX_ACCEL_MM_S2,
    DEFAULT_MAX_ANGULAR_RATE_DEG_S,
    DEFAULT_MAX_GLITCH_S,
    DEFAULT_MAX_SPEED_MM_S,
)
from .trajectory import DEFAULT_MAX_GAP_S, TIME_EPS_S, PoseSamples, Trajectory


@dataclass(frozen=True)
class GlitchLimits:
    """What a tracked body can do (mm, s, deg); a limit of ``inf`` switches its test off."""

    max_speed_mm_s: float = DEFAULT_MAX_SPEED_MM_S
    max_angular_rate_deg_s: float = DEFAULT_MAX_ANGULAR_RATE_DEG_S
    max_accel_mm_s2: float = DEFAULT_MAX_ACCEL_MM_S2
    max_glitch_s: float = DEFAULT_MAX_GLITCH_S

    @classmethod
    def of_session(cls, session, **overrides) -> "GlitchLimits":
        """The limits of ``session.mocap`` with the non-None ``overrides`` (e.g. from the CLI) applied."""
        m = session.mocap
        vals = {k: getattr(m, k) for k in ("max_speed_mm_s", "max_angular_rate_deg_s", "max_accel_mm_s2",
                                           "max_glitch_s")}
        vals.update({k: float(v) for k, v in overrides.items() if v is not None})
        return cls(**vals)


@dataclass(frozen=True)
class Glitch:
    """One glitch of ``body``: affected mocap time ``[t_start_s, t_end_s]`` and why."""

    body: str
    t_start_s: float
    t_end_s: float
    reason: str


def _steps(T: np.ndarray, t: np.ndarray):
    """Per step between consecutive valid samples: dt (s), velocity (mm/s, (K, 3)), angular rate (deg/s)."""
    dt = np.diff(t)
    vel = np.diff(T[:, :3, 3], axis=0) / dt[:, None]
    rel = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])
    ang = np.degrees(Rotation.from_matrix(rel).magnitude()) if len(rel) else np.zeros(0)
    return dt, vel, ang / dt


def _jump_reasons(T: np.ndarray, t: np.ndarray, lim: GlitchLimits) -> dict[int, str]:
    """Step index k (samples k -> k+1) -> why that step is a jump."""
    dt, vel, rate = _steps(T, t)
    speed = np.linalg.norm(vel, axis=1)
    acc = np.full(len(dt), 0.0)
    if len(dt) >= 2:
        a = np.linalg.norm(np.diff(vel, axis=0), axis=1) / (0.5 * (dt[1:] + dt[:-1]))  # at samples 1..K-1
        before = np.concatenate([[0.0], a])        # step k: change from step k-1 into step k
        after = np.concatenate([a, [0.0]])         # step k: change from step k into step k+1
        acc = np.minimum(before, after)
    out: dict[int, str] = {}
    for k in np.flatnonzero((speed > lim.max_speed_mm_s) | (rate > lim.max_angular_rate_deg_s)
                            | (acc > lim.max_accel_mm_s2)):
        step = float(np.linalg.norm(T[k + 1, :3, 3] - T[k, :3, 3]))
        turn = float(rate[k] * dt[k])
        what = []
        if speed[k] > lim.max_speed_mm_s:
            what.append(f"{speed[k]:.0f} mm/s > {lim.max_speed_mm_s:g}")
        if rate[k] > lim.max_angular_rate_deg_s:
            what.append(f"{rate[k]:.0f} deg/s > {lim.max_angular_rate_deg_s:g}")
        if acc[k] > lim.max_accel_mm_s2:
            what.append(f"{acc[k]:.0f} mm/s^2 > {lim.max_accel_mm_s2:g} there and back")
        out[int(k)] = (f"moves {step:.1f} mm and turns {turn:.1f} deg in {dt[k] * 1e3:.1f} ms "
                       f"({', '.join(what)})")
    return out


def _consistent(T: np.ndarray, t: np.ndarray, a: int, b: int, lim: GlitchLimits) -> bool:
    """Samples a and b (valid indices) within the speed and angular-rate limits of each other."""
    dt = float(t[b] - t[a])
    d = float(np.linalg.norm(T[b, :3, 3] - T[a, :3, 3]))
    ang = float(np.degrees(Rotation.from_matrix(T[a, :3, :3].T @ T[b, :3, :3]).magnitude()))
    return d <= lim.max_speed_mm_s * dt and ang <= lim.max_angular_rate_deg_s * dt


def find_glitches(traj: Trajectory, limits: GlitchLimits) -> list[Glitch]:
    """The glitches of ``traj`` under ``limits``, in time order (see the module docstring)."""
    idx = np.flatnonzero(traj.valid)
    if idx.size < 2:
        return []
    T, t = traj.T_mocap_marker[idx], traj.t_mocap_s[idx]
    jumps = _jump_reasons(T, t, limits)
    if not jumps:
        return []
    cuts = sorted(jumps)
    starts = [0] + [k + 1 for k in cuts]
    ends = [k for k in cuts] + [len(t) - 1]            # run r: samples starts[r]..ends[r]
    longest = max(range(len(starts)), key=lambda r: (ends[r] - starts[r], -r))
    out: list[Glitch] = []
    covered: set[int] = set()                           # jumps explained by an excursion
    for r, (s, e) in enumerate(zip(starts, ends, strict=True)):
        if r == longest or t[e] - t[s] > limits.max_glitch_s:
            continue
        a, b = s - 1, e + 1                             # last good sample before, first after
        if a < 0 or b >= len(t) or not _consistent(T, t, a, b, limits):
            continue                                    # at an end, which side is right is unknown
        ang = float(np.degrees(Rotation.from_matrix(T[a, :3, :3].T @ T[s, :3, :3]).magnitude()))
        kind = "flip" if ang > 90.0 else "jump"
        out.append(Glitch(traj.body, float(t[a]), float(t[b]),
                          f"mocap glitch of body {traj.body!r}: {kind} for {t[b] - t[s]:.3f} s ({jumps[a]})"))
        covered.update((a, e))
    for k in cuts:
        if k not in covered:
            out.append(Glitch(traj.body, float(t[k]), float(t[k + 1]),
                              f"mocap glitch of body {traj.body!r}: jump ({jumps[k]})"))
    return sorted(out, key=lambda g: g.t_start_s)


def glitch_reasons(glitches: list[Glitch], t_mocap_s) -> list[str | None]:
    """Per instant of ``t_mocap_s`` ((M,) s) the reason of the glitch it falls in (bounds included), or
    None."""
    q = np.atleast_1d(np.asarray(t_mocap_s, np.float64))
    out: list[str | None] = [None] * q.size
    for g in glitches:
        for m in np.flatnonzero((q >= g.t_start_s - TIME_EPS_S) & (q <= g.t_end_s + TIME_EPS_S)):
            if out[m] is None:
                out[m] = g.reason
    return out


def session_glitches(session, trajectories: dict, limits: GlitchLimits) -> dict[str, list[Glitch]]:
    """body -> its glitches, for the bodies of the session's objects that the export holds."""
    bodies = sorted({o.body for o in session.objects if o.body in trajectories})
    return {b: find_glitches(trajectories[b], limits) for b in bodies}


@dataclass(frozen=True, eq=False)
class GlitchFreeTrajectory(Trajectory):
    """A :class:`Trajectory` whose instants inside one of ``glitches`` have no valid pose: ``sample`` gives
    them ``valid = False`` with the glitch's reason (bounds included, as :func:`glitch_reasons`)."""

    glitches: tuple = ()

    def sample(self, t_mocap_s, max_gap_s: float = DEFAULT_MAX_GAP_S) -> PoseSamples:
        s = super().sample(t_mocap_s, max_gap_s)
        why = glitch_reasons(list(self.glitches), np.atleast_1d(np.asarray(t_mocap_s, np.float64)))
        hit = np.array([w is not None for w in why], bool)
        if not (hit & s.valid).any():
            return s
        T, ok = s.T_mocap_marker.copy(), s.valid.copy()
        T[hit] = np.nan
        ok[hit] = False
        reasons = tuple(w if w is not None else r for w, r in zip(why, s.reasons, strict=True))
        return PoseSamples(T, ok, reasons)


def without_glitches(session, trajectories: dict, limits: GlitchLimits) -> tuple[dict, dict[str, list[Glitch]]]:
    """``trajectories`` (body -> Trajectory) with each tracked object's body that has glitches under
    ``limits`` replaced by a :class:`GlitchFreeTrajectory`, and body -> its glitches (the bodies that
    have any)."""
    found = {b: g for b, g in session_glitches(session, trajectories, limits).items() if g}
    out = dict(trajectories)
    for body, glitches in found.items():
        tr = trajectories[body]
        out[body] = GlitchFreeTrajectory(tr.body, tr.t_mocap_s, tr.T_mocap_marker, tr.valid, tr.source,
                                         tuple(glitches))
    return out, found
