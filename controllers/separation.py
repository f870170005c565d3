"""Separation assurance and dispersion: two corrections of each aircraft's desired direction.

The paper's law aligns every aircraft with one direction; nothing in it keeps two aircraft apart,
and its Prop. 3 assumes a non-degenerate deployment (lambda_min(P) bounded away from 0) without
making it so. This module holds the two terms that do (DESIGN.md section 6, item 9). Both are pure
and vectorised over the swarm; neither changes the airspeed (a fixed-wing cannot stop or hover):
each turns the unit direction m_i that the law then flies within its bank and flight-path limits.

`separation_directions`: each aircraft's m_i turned away from the neighbours it knows of that it
would pass closer than the separation minimum within a time horizon. For a pair (i, j), with the
relative position r = p_j - p_i and velocity w = v_j - v_i, the time of closest approach t* =
clip(-r.w / |w|^2, 0, T_h) and the miss vector d = r + w t* (where j is seen from i then) give the
conflict's weight

    g = clip((D_act - |d|) / (D_act - s), 0, 1) clip(TIME_WEIGHT_SLOPE (1 - t* / T_h), 0, 1)

(s the separation minimum, D_act = (1 + k) s with the margin k = ACTIVATION_MARGIN
clip(|w| / CLOSING_SPEED_REF_MPS, 0, 1), and D_act - s at least MIN_RAMP s: nothing from a
predicted miss of D_act on, the whole correction from s down, and from 1 - 1 / TIME_WEIGHT_SLOPE
of the horizon on; a fast conflict is answered from farther, two aircraft flying side by side at
the formation's spacing not at all).
Given each aircraft's intent (the direction it flies toward, and the turn rate it turns at), the
same is taken along the intended paths too (`predicted_paths`: the course turned onto the intent's
at that rate, then straight on; the minimum sampled at PREDICTION_STEP_S), and a pair's conflict is
the heavier of the two predictions: two aircraft about to turn into each other are in conflict
before they turn. The correction away from j is

    a_ij,h = -d_h / max(|d_h|, s / 2) + TIE_GAIN clip(1 - |d_h| / s, 0, 1) e_ij
    a_ij,D = VERTICAL_SHARE (-d_D / s + TIE_GAIN clip(1 - |d| / s, 0, 1) VERTICAL_TIE z_ij)

with e_ij the horizontal unit vector 90 deg counter-clockwise (seen from above) of w's horizontal
part, (w_E, -w_N) / |w_h|, and z_ij = -sign(d_D) where the miss has a metre or more of height in it
(the lower one descends, the higher climbs), else sign(i - j). Every part of a_ij is antisymmetric
in (i, j) (d, w and sign(i - j) change sign, |d| and g do not), so a_ji = -a_ij: whatever the
geometry, the two aircraft resolve a conflict the same way and move apart, never into each other's
way. The tie part acts where the miss vector vanishes, which is where -d / s has no direction: for
two aircraft head-on (w opposite to the course) e_ij is each aircraft's own right, so both turn
right, as the rules of the air have it (ICAO Annex 2, 3.2.2.2: aircraft approaching head-on each
alter heading to the right); for an overtaking pair the overtaking aircraft turns right and the
overtaken one left (ICAO Annex 2, 3.2.2.4 gives way by the overtaking aircraft's right turn); and,
at one height, the lower index climbs while the higher one descends. The horizontal part is a whole
unit away from the other's predicted point from half the minimum on, whatever the height in the
miss, and the vertical part counts in proportion to the miss times VERTICAL_SHARE: a flight-path
limit of a few degrees buys little height in the seconds of a conflict, and the turn buys distance
(measured: two aircraft 20 m apart in height, one turning under the other, came within 25 m while
the horizontal push was -d_h / s). With the correction c_i =
sum_j g_ij a_ij and the severity G_i = max_j g_ij, each aircraft flies

    m_i' = unit((1 - G_i) m_i + G_i unit(x_i + GAIN c_i))

with x_i its own course (the unit velocity), and m_i itself, exactly, where no neighbour weighs.
The avoidance direction is taken from the aircraft's course, not from m_i: an m_i behind the
aircraft (the turn round after the source is passed) would otherwise outweigh any correction and
keep the aircraft turning the way it was, into its neighbour; from its course the aircraft turns
the avoidance's way, by atan(GAIN |c_i|) at most 90 deg off, and a whole conflict (G_i = 1) flies
that alone. The form is Reynolds' (1987) separation steering, taken at the predicted closest point
of approach as velocity obstacles do (Fiorini and Shiller 1998: the conflict is the relative
velocity that brings the miss distance below the minimum within the horizon) and made reciprocal as
in reciprocal velocity obstacles (van den Berg, Lin and Manocha 2008: each aircraft takes its share
of the avoidance, both the same way). T_h (`horizon_s`) is HORIZON_HALF_TURNS half turns at the
bank limit, pi V / (g tan(phi_max)): the time a fixed-wing takes to fly its course round by 180
deg, in which two aircraft that turn away from each other gain two turn diameters.

The course flown (`candidate_courses`, where each aircraft's intent is given): the horizontal part
of unit(x_i + GAIN c_i) is replaced by the best of a fan of candidate courses, each predicted along
its turn against the neighbours' predicted paths. The vector sum alone has two failures that the
flown runs showed (`--n 10 --estimator consensus --comm-range-m 140 --mesh-drop-rate 0.1`): an
aircraft between two conflicts, one on each side, gets corrections that cancel and flies straight
on between them; and a predicted miss that sweeps through zero as the aircraft turn (or as the
heavier prediction switches between the straight and the intended paths) flips the correction
from one side to the other between two ticks. The fan is the velocity-obstacle choice itself
(Fiorini and Shiller 1998: the velocity outside every obstacle nearest the preferred one), in the
course a fixed-wing can fly (as the selective velocity obstacle method of Jenie, van Kampen, de
Visser, Ellerbroek and Hoekstra, J. Guidance, Control, and Dynamics, 2015, deconflicts UAVs), kept
reciprocal by a cost on the side against the antisymmetric correction's, and held by a cost on
changing its mind (W_HOLD).

`dispersion_directions`: while lambda_min(P) is below a floor (plus DISPERSION_BAND of it), each
aircraft's m_i gains a component along the gradient of lambda_min(P) with respect to its own
position, which for a simple smallest eigenvalue with unit eigenvector v is (2 / N) (v . (p_i - c))
v (the first-order perturbation of a symmetric matrix's eigenvalue): each aircraft moves away from
the deployment's thinnest plane, on its own side of it, so lambda_min(P) grows. The paper
(Assumption on lambda_min(P) in Prop. 3) assumes the deployment stays non-degenerate and leaves a
distributed adjustment of its covariance out of scope, naming the combination with dispersion-based
algorithms (Chen et al. 2025) as future work to strengthen the deployment's guarantees; this term
is that combination in its simplest form, an ascent of lambda_min(P) itself. The component is
DISPERSION_GAIN ramp sign(v . x_i) v, with the ramp clip((floor (1 + DISPERSION_BAND) - lambda_min)
/ (floor DISPERSION_BAND), 0, 1): the sign and not the gradient's magnitude, since the gradient
vanishes with the spread it should restore; an aircraft on the plane itself (|v . x_i| below
DISPERSION_ON_PLANE_M) goes up or down by the parity of its index.
"""

from __future__ import annotations

import math

import numpy as np

from controllers import vec

DEFAULT_DISPERSION_FLOOR_M2 = 50.0
"""The dispersion term's default floor on lambda_min(P), m^2 (an RMS spread of about 7 m along the
deployment's thinnest direction). The default deployment's lambda_min(P) is about 199 m^2 and
stays nearly constant: the floor does not act there."""

MAX_SEPARATION_M = 1000.0
"""The largest separation minimum a configuration accepts: beyond a kilometre no swarm stays
together (the scenario's and python -m bridge's bound)."""
MAX_DISPERSION_FLOOR_M2 = 1e6
"""The largest dispersion floor a configuration accepts: (1 km)^2 is no swarm's deployment."""

GAIN = 2.0
"""Weight of the separation correction against the unit m_i: a whole conflict turns m_i by
atan(GAIN |a|), about 63 deg for |a| = 1."""
ACTIVATION_MARGIN = 1.0
"""The separation correction starts at a predicted miss of (1 + this) x the separation minimum,
for a pair closing at CLOSING_SPEED_REF_MPS or faster (in proportion below: two aircraft flying
side by side at the formation's spacing are no conflict)."""
CLOSING_SPEED_REF_MPS = 20.0
"""The relative speed from which a conflict is answered from the whole margin on, m/s."""
MIN_RAMP = 0.1
"""The conflict's weight grows from 0 to 1 over at least this fraction of the minimum."""
TIE_GAIN = 1.0
"""Weight of the tie rule (turn right head-on, the lower index climbs) where the miss vanishes."""
VERTICAL_TIE = 0.5
"""The tie rule's vertical part against its horizontal one."""
VERTICAL_SHARE = 0.5
"""What the correction's vertical part counts against its horizontal one."""
HORIZON_HALF_TURNS = 1.0
"""The look-ahead T_h in half turns at the bank limit (pi V / (g tan(phi_max)))."""
DISPERSION_GAIN = 0.5
"""Weight of the dispersion component against the unit m_i."""
DISPERSION_BAND = 0.5
"""The dispersion component ramps in from (1 + this) x the floor down to the floor."""
DISPERSION_ON_PLANE_M = 0.1
"""An aircraft within this of the thinnest plane through the centroid takes its side by parity."""

REACH_SLACK = 0.01
REACH_SLACK_M = 1.0
"""conflicts() follows the predicted paths of the pairs within (|v_i| + |v_j|) T_h plus the
conflict's reach of each other, that widened by this fraction and these metres."""

CANDIDATE_STEP_DEG = 15.0
CANDIDATE_MAX_DEG = 90.0
"""The course flown in a conflict is chosen among the course plus multiples of the step, up to the
largest offset either way (candidate_courses): 90 deg is a turn at the bank limit for the whole
conflict, and an offset beyond it (the course behind the aircraft) the law would fly as a turn
round on the swarm's side, not the candidate's."""
W_DEVIATION = 0.3
"""A candidate's cost per half turn away from the seeking course, against a whole conflict's 1."""
W_SIDE = 0.3
"""A candidate's cost on the side against the correction's (the reciprocal part of the choice)."""
W_HOLD = 0.4
"""A candidate's cost per half turn away from the course chosen at the last step: a conflict's
answer does not change its mind for less (measured: at 0.1 the two aircraft of one conflict each
turned back toward their seeking courses mid-conflict, and the bank reversal this took let them
meet 6 m apart; at 1.0 the choice stayed on answers the geometry had left)."""
RIGHT_BONUS = 0.01
"""A right turn's edge over a left one of equal cost (head-on, both turn right: ICAO Annex 2)."""

PREDICTION_STEP_S = 0.125
"""The sampling step of the predicted paths (the control tick's)."""
TIME_WEIGHT_SLOPE = 4.0
"""The conflict's weight is whole up to (1 - 1 / this) of the horizon, and 0 at its end."""

_EPS = 1e-9


def horizon_s(turn_rate_max_rps: float) -> float:
    """T_h: HORIZON_HALF_TURNS x pi / omega_max, the time to turn the course round at the bank
    limit (omega_max = g tan(phi_max) / V, CoordinatorConfig.omega_m_max_rps)."""
    if not (math.isfinite(turn_rate_max_rps) and turn_rate_max_rps > 0.0):
        raise ValueError(f"turn_rate_max_rps must be finite and > 0, got {turn_rate_max_rps}")
    return HORIZON_HALF_TURNS * math.pi / turn_rate_max_rps


def _unit_rows(x: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    ok = n > _EPS
    return np.where(ok, x / np.where(ok, n, 1.0), fallback)


def predicted_paths(
    pos_ned_m: np.ndarray,
    vel_ned_mps: np.ndarray,
    intent_ned: np.ndarray,
    turn_rate_rps: float,
    horizon_s: float,
    dt_s: float = PREDICTION_STEP_S,
) -> tuple[np.ndarray, np.ndarray]:
    """Each aircraft's predicted positions over the horizon, (times (K,), positions (K, N, 3)):
    its ground speed and climb rate kept, its course turned toward its intent's (the direction
    it is flying toward) at turn_rate_rps until it is on it, then straight on. A row whose
    intent has no horizontal part (or is not finite) flies straight on."""
    p = np.asarray(pos_ned_m, dtype=float)
    v = np.asarray(vel_ned_mps, dtype=float)
    m = np.asarray(intent_ned, dtype=float)
    k = int(math.ceil(horizon_s / dt_s))
    times = np.linspace(0.0, horizon_s, k + 1)
    step = horizon_s / k
    speed_h = np.hypot(v[:, 0], v[:, 1])
    psi = np.arctan2(v[:, 1], v[:, 0])
    mh = np.hypot(m[:, 0], m[:, 1])
    has = np.isfinite(mh) & (mh > 1e-6)
    psi_m = np.where(has, np.arctan2(np.nan_to_num(m[:, 1]), np.nan_to_num(m[:, 0])), psi)
    turn = (psi_m - psi + np.pi) % (2.0 * np.pi) - np.pi  # the smallest turn onto it, rad
    # the course at mid-step, so that the arc's chord is followed (all steps at once; the running
    # sums below add the steps in order, as a step-by-step loop would)
    tau = (np.arange(1, k + 1) - 0.5)[:, None] * step
    heading = psi + np.sign(turn) * np.minimum(turn_rate_rps * tau, np.abs(turn))
    out = np.empty((k + 1,) + p.shape)
    out[0] = p
    out[1:, :, 0] = speed_h * np.cos(heading) * step
    out[1:, :, 1] = speed_h * np.sin(heading) * step
    out[1:, :, 2] = v[:, 2] * step
    np.cumsum(out, axis=0, out=out)
    return times, out


def conflicts(
    pos_ned_m: np.ndarray,
    vel_ned_mps: np.ndarray,
    separation_m: float,
    horizon_s: float,
    intent_ned: np.ndarray | None = None,
    turn_rate_rps: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every pair's closest approach within the horizon: (t* (N, N) s, d (N, N, 3) m, the
    conflict's weight g (N, N) in [0, 1]), row i seen from aircraft i (d[i, j] is where j is
    relative to i at t*). Straight paths (closed form) without an intent; with intent_ned
    (N, 3) and turn_rate_rps, the paths of `predicted_paths`, sampled. The diagonal, and a pair
    with a non-finite state, weigh 0."""
    p = np.asarray(pos_ned_m, dtype=float)
    v = np.asarray(vel_ned_mps, dtype=float)
    r = p[None, :, :] - p[:, None, :]
    w = v[None, :, :] - v[:, None, :]
    ww = np.einsum("ijk,ijk->ij", w, w)
    rw = np.einsum("ijk,ijk->ij", r, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(ww > _EPS, -rw / np.where(ww > _EPS, ww, 1.0), 0.0)
    t = np.clip(np.nan_to_num(t, nan=0.0), 0.0, horizon_s)
    d = r + w * t[:, :, None]
    closing = np.sqrt(ww)
    g = _weight(d, t, closing, separation_m, horizon_s)
    if intent_ned is not None and turn_rate_rps is not None:
        # the intended paths too: the pair's conflict is the heavier of the two predictions
        times, path = predicted_paths(p, v, intent_ned, turn_rate_rps, horizon_s)
        # Only the pairs that can come within the conflict's reach in the horizon: a path of
        # `predicted_paths` moves at its aircraft's speed |v| (its ground speed and climb rate
        # kept), so a pair farther apart than (|v_i| + |v_j|) T_h plus (1 + ACTIVATION_MARGIN)
        # s weighs 0 on any pair of such paths, and keeps its straight-line (t, d, g) as it
        # would (with REACH_SLACK for the sums' rounding).
        speed = np.linalg.norm(v, axis=-1)
        reach = (speed[:, None] + speed[None, :]) * horizon_s * (1.0 + REACH_SLACK) + (
            (1.0 + ACTIVATION_MARGIN) * separation_m * (1.0 + REACH_SLACK) + REACH_SLACK_M
        )
        near = np.linalg.norm(r, axis=-1) <= reach
        np.fill_diagonal(near, False)
        i_p, j_p = np.nonzero(near)
        if len(i_p):
            # j seen from i at every step, (K, P, 3) for the P pairs, one component at a time
            rel = np.empty((len(times), len(i_p), 3))
            for c in range(3):
                np.subtract(path[:, j_p, c], path[:, i_p, c], out=rel[..., c])
            dist2 = np.einsum("kpc,kpc->kp", rel, rel)
            kmin = np.argmin(np.nan_to_num(dist2, nan=np.inf), axis=0)
            t_p = times[kmin]
            d_p = rel[kmin, np.arange(len(i_p))]
            g_p = _weight(d_p, t_p, closing[i_p, j_p], separation_m, horizon_s)
            turned = g_p > g[i_p, j_p]
            it, jt = i_p[turned], j_p[turned]
            t[it, jt] = t_p[turned]
            d[it, jt] = d_p[turned]
            g[it, jt] = g_p[turned]
    np.fill_diagonal(g, 0.0)
    return t, d, g


def _weight(
    d: np.ndarray, t: np.ndarray, closing_mps: np.ndarray, separation_m: float, horizon_s: float
) -> np.ndarray:
    """A conflict's weight from its miss vector, its time and the pair's relative speed (the
    module's docstring), (N, N)."""
    dist = np.linalg.norm(d, axis=-1)
    s = float(separation_m)
    margin = ACTIVATION_MARGIN * np.clip(closing_mps / CLOSING_SPEED_REF_MPS, 0.0, 1.0)
    ramp = np.maximum(margin, MIN_RAMP) * s
    g = np.clip((s * (1.0 + margin) - dist) / ramp, 0.0, 1.0) * np.clip(
        TIME_WEIGHT_SLOPE * (1.0 - t / horizon_s), 0.0, 1.0
    )
    return np.nan_to_num(g, nan=0.0)


def corrections(
    pos_ned_m: np.ndarray,
    vel_ned_mps: np.ndarray,
    neighbours: np.ndarray,
    separation_m: float,
    horizon_s: float,
    intent_ned: np.ndarray | None = None,
    turn_rate_rps: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Each aircraft's separation correction c_i = sum_j g_ij a_ij (N, 3) and its conflict's
    severity G_i = max_j g_ij (N,) in [0, 1] (the module's docstring). neighbours (N, N) bool:
    row i the aircraft i knows of (its own entry ignored); a row with a non-finite position or
    velocity is no one's neighbour and has no correction. For any two aircraft that know of each
    other and of no one else, c_j = -c_i."""
    p = np.asarray(pos_ned_m, dtype=float)
    v = np.asarray(vel_ned_mps, dtype=float)
    n = len(p)
    ok = np.isfinite(p).all(axis=-1) & np.isfinite(v).all(axis=-1)
    known = np.asarray(neighbours, dtype=bool) & ok[None, :] & ok[:, None]
    p0 = np.where(ok[:, None], p, 0.0)
    v0 = np.where(ok[:, None], v, 0.0)
    intent = None if intent_ned is None else np.where(ok[:, None], intent_ned, np.nan)
    _, d, g = conflicts(p0, v0, separation_m, horizon_s, intent, turn_rate_rps)
    g = np.where(known, g, 0.0)
    severity = g.max(axis=1) if n else np.zeros(0)
    if not (severity > 0.0).any():
        return np.zeros((n, 3)), severity
    s = float(separation_m)
    w = v0[None, :, :] - v0[:, None, :]
    e = np.stack([w[..., 1], -w[..., 0], np.zeros_like(w[..., 0])], axis=-1)
    e = _unit_rows(e, np.zeros(3))
    idx = np.arange(n)
    # vertically: away from the other where the miss has a vertical part (a metre or more),
    # else the lower index climbs
    by_index = np.sign(idx[:, None] - idx[None, :])
    e[..., 2] = VERTICAL_TIE * np.where(np.abs(d[..., 2]) >= 1.0, -np.sign(d[..., 2]), by_index)
    # horizontally a whole unit away from the other's predicted point (a flight-path limit of a
    # few degrees cannot resolve a conflict that is mostly vertical in time), fading out within
    # half the minimum, where the tie rule takes over; vertically in proportion to the miss
    d_h = np.linalg.norm(d[..., :2], axis=-1)
    tie_h = TIE_GAIN * np.clip(1.0 - d_h / s, 0.0, 1.0)
    tie_v = TIE_GAIN * np.clip(1.0 - np.linalg.norm(d, axis=-1) / s, 0.0, 1.0)
    a = np.empty_like(d)
    a[..., :2] = -d[..., :2] / np.maximum(d_h, 0.5 * s)[..., None] + tie_h[..., None] * e[..., :2]
    a[..., 2] = VERTICAL_SHARE * (-d[..., 2] / s + tie_v * e[..., 2])
    return np.einsum("ij,ijk->ik", g, a), severity


def separation_directions(
    m_ned: np.ndarray,
    pos_ned_m: np.ndarray,
    vel_ned_mps: np.ndarray,
    neighbours: np.ndarray,
    separation_m: float,
    horizon_s: float,
    turn_rate_rps: float | None = None,
    chosen_rad: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Each aircraft's direction turned away from its conflicts (the module's docstring):
    (m' (N, 3), active (N,) bool). neighbours (N, N) bool: row i the aircraft i knows of (its
    own entry ignored). turn_rate_rps given, each path is predicted turning toward its m_i at
    that rate (`predicted_paths`: the aircraft's intent), else straight on. A row with a
    non-finite direction, position or velocity is neither corrected nor a neighbour; a row
    without a conflict is m_i exactly. separation_m 0: no correction at all."""
    m = np.asarray(m_ned, dtype=float)
    n = len(m)
    if separation_m <= 0.0 or n < 2:
        return m, np.zeros(n, dtype=bool)
    v = np.asarray(vel_ned_mps, dtype=float)
    known = np.asarray(neighbours, dtype=bool) & np.isfinite(m).all(axis=-1)[:, None]
    intent = m if turn_rate_rps is not None else None
    c, severity = corrections(pos_ned_m, v, known, separation_m, horizon_s, intent, turn_rate_rps)
    active = severity > 0.0
    if not active.any():
        return m, active
    x = _unit_rows(np.where(active[:, None], v, 0.0), np.zeros(3))
    avoid = _unit_rows(x + GAIN * c, x)
    if turn_rate_rps is not None:  # the course flown: the candidate of least cost
        avoid = candidate_courses(
            avoid, m, pos_ned_m, v, known, c, active, separation_m, horizon_s, turn_rate_rps,
            chosen_rad,
        )  # fmt: skip
    G = severity[:, None]
    mixed = (1.0 - G) * np.where(active[:, None], m, 0.0) + G * avoid
    m_new = _unit_rows(mixed, avoid)
    return np.where(active[:, None], m_new, m), active


def candidate_courses(
    avoid_ned: np.ndarray,
    m_ned: np.ndarray,
    pos_ned_m: np.ndarray,
    vel_ned_mps: np.ndarray,
    neighbours: np.ndarray,
    correction: np.ndarray,
    active: np.ndarray,
    separation_m: float,
    horizon_s: float,
    turn_rate_rps: float,
    chosen_rad: np.ndarray | None = None,
) -> np.ndarray:
    """Each active aircraft's avoidance direction with its horizontal course chosen among
    candidates (the module's docstring, "the course flown"): (N, 3) unit, avoid_ned's vertical
    part kept, every other row avoid_ned exactly. The candidates are the aircraft's course plus
    k CANDIDATE_STEP_DEG up to CANDIDATE_MAX_DEG either way, each predicted as
    `predicted_paths` flies an intent (the course turned onto it at turn_rate_rps, then straight
    on), against the predicted paths of the neighbours it knows of, flying their own intents
    (m_ned). Each candidate costs

        max_j g_j + W_DEVIATION |course - seeking course| / pi + W_SIDE (against the correction's
        side) + W_HOLD |course - last chosen| / pi - RIGHT_BONUS (a right turn)

    with g_j the conflict's weight along the candidate (`conflicts`' form), the correction's
    side the sign of `correction` across the course (the reciprocal part: two aircraft in one
    conflict each take the side that their antisymmetric corrections give them; 0.5 of it for
    flying straight on), and the candidate of least cost is flown. chosen_rad (N,) or None: each
    row's last chosen course, rad (NaN: none), read and updated in place (NaN where not active).
    """
    p = np.asarray(pos_ned_m, dtype=float)
    v = np.asarray(vel_ned_mps, dtype=float)
    m = np.asarray(m_ned, dtype=float)
    out = np.array(avoid_ned, dtype=float)
    ok = np.isfinite(p).all(axis=-1) & np.isfinite(v).all(axis=-1) & np.isfinite(m).all(axis=-1)
    times, paths = predicted_paths(
        np.where(ok[:, None], p, 0.0), np.where(ok[:, None], v, 0.0),
        np.where(ok[:, None], m, np.nan), turn_rate_rps, horizon_s,
    )  # fmt: skip
    offsets = np.radians(
        np.arange(-CANDIDATE_MAX_DEG, CANDIDATE_MAX_DEG + 1e-9, CANDIDATE_STEP_DEG)
    )
    n_c = len(offsets)
    psi = np.arctan2(v[:, 1], v[:, 0])
    for i in np.flatnonzero(active & ok):
        nb = np.flatnonzero(np.asarray(neighbours[i], dtype=bool) & ok)
        nb = nb[nb != i]
        if not len(nb):
            continue
        courses = psi[i] + offsets
        intents = np.stack([np.cos(courses), np.sin(courses), np.zeros(n_c)], axis=-1)
        _, mine = predicted_paths(
            np.repeat(p[i : i + 1], n_c, axis=0), np.repeat(v[i : i + 1], n_c, axis=0),
            intents, turn_rate_rps, horizon_s,
        )  # fmt: skip
        rel = paths[:, None, nb, :] - mine[:, :, None, :]  # (K, candidates, neighbours, 3)
        kmin = np.argmin(np.einsum("kcjx,kcjx->kcj", rel, rel), axis=0)
        cand, nbr = np.meshgrid(np.arange(n_c), np.arange(len(nb)), indexing="ij")
        closing = np.broadcast_to(np.linalg.norm(v[nb] - v[i], axis=-1), kmin.shape)
        g = _weight(rel[kmin, cand, nbr], times[kmin], closing, separation_m, horizon_s)
        seeking = psi[i] if math.hypot(m[i, 0], m[i, 1]) <= 1e-6 else math.atan2(m[i, 1], m[i, 0])
        right = np.array([-math.sin(psi[i]), math.cos(psi[i])])
        across = float(np.clip(correction[i, :2] @ right, -1.0, 1.0))
        against = np.where(offsets == 0.0, 0.5 * abs(across),
                           np.clip(-np.sign(offsets) * across, 0.0, 1.0))  # fmt: skip
        cost = (
            g.max(axis=1)
            + W_DEVIATION * np.abs(vec.wrap(courses - seeking)) / np.pi
            + W_SIDE * against
            - RIGHT_BONUS * (offsets > 0.0)
        )
        if chosen_rad is not None and np.isfinite(chosen_rad[i]):
            cost = cost + W_HOLD * np.abs(vec.wrap(courses - chosen_rad[i])) / np.pi
        best = int(np.argmin(cost))
        if chosen_rad is not None:
            chosen_rad[i] = courses[best]
        z = float(np.clip(out[i, 2], -1.0, 1.0))
        h = math.sqrt(1.0 - z * z)
        out[i] = (h * math.cos(courses[best]), h * math.sin(courses[best]), z)
    if chosen_rad is not None:
        chosen_rad[~active] = np.nan
    return out


def dispersion_directions(
    m_ned: np.ndarray,
    pos_ned_m: np.ndarray,
    centroid_ned_m: np.ndarray,
    P_m2: np.ndarray,
    floor_m2: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Each aircraft's direction with the dispersion component (the module's docstring):
    (m' (N, 3), active (N,) bool). centroid_ned_m (3,) or (N, 3) and P_m2 (3, 3) or (N, 3, 3):
    the deployment each aircraft knows (the swarm's, or its own estimate's under consensus).
    floor_m2 0, or a row with a non-finite direction, P or position: m_i exactly."""
    m = np.asarray(m_ned, dtype=float)
    n = len(m)
    if floor_m2 <= 0.0 or n == 0:
        return m, np.zeros(n, dtype=bool)
    p = np.asarray(pos_ned_m, dtype=float)
    c = np.broadcast_to(np.asarray(centroid_ned_m, dtype=float), (n, 3))
    P = np.broadcast_to(np.asarray(P_m2, dtype=float), (n, 3, 3))
    ok = (
        np.isfinite(m).all(axis=-1)
        & np.isfinite(p).all(axis=-1)
        & np.isfinite(c).all(axis=-1)
        & np.isfinite(P).all(axis=(-2, -1))
    )
    if not ok.any():
        return m, np.zeros(n, dtype=bool)
    Ps = np.where(ok[:, None, None], 0.5 * (P + np.swapaxes(P, 1, 2)), np.eye(3))
    ev, vecs = np.linalg.eigh(Ps)
    lam = ev[:, 0]
    top = floor_m2 * (1.0 + DISPERSION_BAND)
    ramp = np.clip((top - lam) / (floor_m2 * DISPERSION_BAND), 0.0, 1.0)
    active = ok & (ramp > 0.0)
    if not active.any():
        return m, active
    v = vecs[:, :, 0]
    along = np.einsum("ij,ij->i", v, np.where(ok[:, None], p - c, 0.0))
    parity = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    side = np.where(np.abs(along) > DISPERSION_ON_PLANE_M, np.sign(along), parity)
    push = (DISPERSION_GAIN * ramp * side)[:, None] * v
    m_new = _unit_rows(np.where(active[:, None], m, 0.0) + push, m)
    return np.where(active[:, None], m_new, m), active


__all__ = [
    "ACTIVATION_MARGIN",
    "CANDIDATE_MAX_DEG",
    "CANDIDATE_STEP_DEG",
    "DEFAULT_DISPERSION_FLOOR_M2",
    "DISPERSION_BAND",
    "DISPERSION_GAIN",
    "DISPERSION_ON_PLANE_M",
    "GAIN",
    "HORIZON_HALF_TURNS",
    "MAX_DISPERSION_FLOOR_M2",
    "MAX_SEPARATION_M",
    "PREDICTION_STEP_S",
    "RIGHT_BONUS",
    "TIE_GAIN",
    "TIME_WEIGHT_SLOPE",
    "VERTICAL_SHARE",
    "VERTICAL_TIE",
    "W_DEVIATION",
    "W_HOLD",
    "W_SIDE",
    "candidate_courses",
    "conflicts",
    "corrections",
    "dispersion_directions",
    "horizon_s",
    "predicted_paths",
    "separation_directions",
]
