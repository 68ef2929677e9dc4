"""Thermal calibration: sensor bias (and scale) against temperature.

The unit rests on one or more faces while its temperature changes (chamber
setpoints with soaks, or a slow continuous ramp). Per channel the model is a
polynomial about a reference temperature ``T0``::

    bias_i(T) = sum_k c_ik (T - T0)^k,          k = 0 .. order <= 3

(the firmwares' limit: PX4 ``TC_*_X0..X3``, ArduPilot ``INS_TCAL1_*1..3``).
For accelerometers the nominal gravity of the face is removed first
(``y = mean - g u``, ``u`` the up vector of the face label: on ``-z`` the z
accelerometer reads about -g). When opposite faces are captured for an axis,
the columns ``g u_j`` (constant scale/misalignment) and ``g u_i (T - T0)^k``
(the axis' scale against temperature) join the design, so the bias is
separated from the scale; with a single face the bias absorbs
``(M - I) g u``, which is what a correction at that attitude must remove.

Method (numerically):

1. The samples are averaged in blocks of ``block_s`` seconds (mean
   temperature, mean output, in-block spread and temperature rate).
2. The polynomial order is chosen by K-fold cross-validation over the blocks
   (folds interleaved by temperature rank, so every fold spans the range),
   pooled over the channels (each normalised by its residual variance at the
   highest order), with the one-standard-error rule (Hastie, Tibshirani &
   Friedman, *Elements of Statistical Learning*, 2nd ed., sec. 7.10): the
   lowest order whose CV error is within one standard error of the best.
3. Ordinary least squares on the block means. The coefficient covariance is
   ``s^2 (X^T X)^-1 (1 + rho)/(1 - rho)`` with ``rho`` the lag-1
   autocorrelation of the residuals in time order: block means share the
   sensor's Gauss-Markov bias wander, and the AR(1) factor is the variance
   inflation of a mean of correlated errors (regressors that vary slowly in
   time). The 1-sigma band is ``sqrt(x(T)^T C x(T))``.
4. Hysteresis: the same order fitted to blocks approached while warming and
   while cooling; the largest difference over the overlap is reported.

:func:`correct` applies the fit: ``corrected = raw - bias(clip(T))`` (the
temperature clipped to the calibrated range, as both firmwares do).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import comb

import numpy as np

from .checks import Check
from .earth import G0
from .errors import InputError

__all__ = [
    "MAX_ORDER",
    "MIN_RANGE_C",
    "FACE_UP",
    "ThermalSegment",
    "ThermalFit",
    "poly_eval",
    "reexpand",
    "fit_thermal",
    "correct",
]

#: Highest order both firmwares store (PX4 X0..X3, ArduPilot 1st..3rd).
MAX_ORDER = 3
#: Smallest temperature span accepted; ArduPilot's learner also insists on
#: 15 C (TEMP_RANGE_MIN in libraries/AP_InertialSensor/AP_InertialSensor_tempcal.cpp).
MIN_RANGE_C = 15.0

FACE_UP = {
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0), "-z": (0.0, 0.0, -1.0),
}

CHANNELS = ("ax", "ay", "az", "gx", "gy", "gz")


@dataclass
class ThermalSegment:
    """One capture at rest: ``samples`` (n, 6) SI [ax ay az gx gy gz], ``temperature_c`` (n,)."""

    samples: np.ndarray
    temperature_c: np.ndarray
    face: str = "-z"


def poly_eval(coeffs, dt) -> np.ndarray:
    """``sum_k c_k dt^k`` for coefficient rows ``coeffs`` (..., order+1); returns (n, rows)."""
    c = np.atleast_2d(np.asarray(coeffs, dtype=float))
    dt = np.atleast_1d(np.asarray(dt, dtype=float))
    powers = dt[:, None] ** np.arange(c.shape[1])[None, :]
    return powers @ c.T


def reexpand(coeffs, old_ref: float, new_ref: float) -> np.ndarray:
    """The same polynomials written about ``new_ref``: ``p(T - old) = q(T - new)``.

    Binomial expansion: with ``d = new - old``,
    ``q_j = sum_{k >= j} c_k C(k, j) d^(k - j)``.
    """
    c = np.atleast_2d(np.asarray(coeffs, dtype=float))
    d = float(new_ref) - float(old_ref)
    n = c.shape[1]
    t = np.zeros((n, n))
    for k in range(n):
        for j in range(k + 1):
            t[k, j] = comb(k, j) * d ** (k - j)
    return c @ t


@dataclass
class ThermalFit:
    """Result of :func:`fit_thermal` (SI; temperatures in deg C)."""

    reference_c: float
    range_c: tuple[float, float]
    order: int
    accel_bias_poly: np.ndarray          # (3, order+1)
    gyro_bias_poly: np.ndarray           # (3, order+1)
    accel_bias_cov: np.ndarray           # (3, order+1, order+1)
    gyro_bias_cov: np.ndarray
    accel_scale_poly: list               # per axis (order+1,) of scale_i(T), or None when not separable
    residual_rms: np.ndarray             # (6,)
    rho: np.ndarray                      # (6,) lag-1 residual autocorrelation used
    cv_scores: dict                      # order -> pooled normalised CV error
    hysteresis: dict | None
    checks: list
    blocks: dict = field(default_factory=dict)

    def bias(self, temperature_c) -> np.ndarray:
        """bias(T) (n, 6): accel m/s^2 then gyro rad/s (T not clipped)."""
        dt = np.atleast_1d(np.asarray(temperature_c, dtype=float)) - self.reference_c
        return np.hstack([poly_eval(self.accel_bias_poly, dt), poly_eval(self.gyro_bias_poly, dt)])

    def sigma(self, temperature_c) -> np.ndarray:
        """1-sigma band of bias(T) (n, 6)."""
        dt = np.atleast_1d(np.asarray(temperature_c, dtype=float)) - self.reference_c
        x = dt[:, None] ** np.arange(self.order + 1)[None, :]
        covs = np.concatenate([self.accel_bias_cov, self.gyro_bias_cov])
        return np.sqrt(np.maximum(np.einsum("nk,ckl,nl->nc", x, covs, x), 0.0))

    def correct(self, samples, temperature_c) -> np.ndarray:
        return correct(self, samples, temperature_c)

    def uncertainty(self) -> dict:
        """1-sigma of the coefficients (same shape as the polynomials)."""
        return {
            "accel": {"bias_poly": np.sqrt(np.diagonal(self.accel_bias_cov, axis1=1, axis2=2)).tolist()},
            "gyro": {"bias_poly": np.sqrt(np.diagonal(self.gyro_bias_cov, axis1=1, axis2=2)).tolist()},
        }

    def to_dict(self) -> dict:
        grid = np.linspace(self.range_c[0], self.range_c[1], 41)
        b, s = self.bias(grid), self.sigma(grid)
        return {
            "reference_c": float(self.reference_c),
            "range_c": [float(self.range_c[0]), float(self.range_c[1])],
            "order": int(self.order),
            "accel": {"bias_poly": self.accel_bias_poly.tolist(),
                      "scale_poly": [None if p is None else list(map(float, p)) for p in self.accel_scale_poly]},
            "gyro": {"bias_poly": self.gyro_bias_poly.tolist()},
            "uncertainty": self.uncertainty(),
            "residual_rms": self.residual_rms.tolist(),
            "cv": {str(k): float(v) for k, v in self.cv_scores.items()},
            "hysteresis": self.hysteresis,
            "checks": [c.to_dict() for c in self.checks],
            "curve": {"temperature_c": grid.tolist(), "bias": b.tolist(), "sigma": s.tolist()},
            "blocks": self.blocks,
        }


def correct(fit: ThermalFit, samples, temperature_c) -> np.ndarray:
    """Remove bias(T): ``raw - bias(clip(T, Tmin, Tmax))`` for samples (n, 6).

    The clipping is what PX4 (``calc_thermal_offsets_3D`` in
    src/modules/temperature_compensation/TemperatureCompensation.cpp) and
    ArduPilot (``TCal::correct_sensor``) do outside the calibrated range.
    """
    x = np.atleast_2d(np.asarray(samples, dtype=float))
    t = np.atleast_1d(np.asarray(temperature_c, dtype=float))
    if x.shape[1] != 6:
        raise InputError("samples", f"rows need 6 values [ax, ay, az, gx, gy, gz], got {x.shape[1]}")
    if t.shape[0] != x.shape[0]:
        raise InputError("temperature_c", f"{t.shape[0]} temperatures for {x.shape[0]} samples; give one per sample")
    t = np.clip(t, fit.range_c[0], fit.range_c[1])
    return x - fit.bias(t)


# --------------------------------------------------------------------------- blocks
def _blocks(segments, rate_hz, block_s):
    """Block means (time order): T, y (6), spread (6), rate (C/s), up (3), t, segment index."""
    n_b = max(int(round(block_s * rate_hz)), 2)
    out = {k: [] for k in ("T", "mean", "std", "rate", "up", "t", "seg")}
    t0 = 0.0
    for si, seg in enumerate(segments):
        x, temp = seg.samples, seg.temperature_c
        n = x.shape[0]
        nblk = n // n_b
        rem = n - nblk * n_b
        if rem >= n_b // 2:
            nblk += 1
        tt = np.arange(n) / rate_hz
        for b in range(nblk):
            sl = slice(b * n_b, min((b + 1) * n_b, n))
            xb, tb, ts = x[sl], temp[sl], tt[sl]
            out["T"].append(float(tb.mean()))
            out["mean"].append(xb.mean(axis=0))
            out["std"].append(xb.std(axis=0))
            out["rate"].append(float(np.polyfit(ts - ts.mean(), tb, 1)[0]) if len(ts) > 2 else 0.0)
            out["up"].append(FACE_UP[seg.face])
            out["t"].append(t0 + float(ts.mean()))
            out["seg"].append(si)
        t0 += n / rate_hz
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}


def _design(dt, up, i, order, gravity, accel, scale_axes):
    """Columns for channel i: bias poly, then (accel) g u_j constants and g u_i dT^k (scale)."""
    cols = [dt ** k for k in range(order + 1)]
    names = [("bias", k) for k in range(order + 1)]
    if accel:
        for j in scale_axes:
            cols.append(gravity * up[:, j])
            names.append(("matrix", j))
        if i in scale_axes:
            for k in range(1, order + 1):
                cols.append(gravity * up[:, i] * dt ** k)
                names.append(("scale", k))
    return np.column_stack(cols), names


def _ols(x, y):
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    r = y - x @ coef
    return coef, r


def _chunks(seg, t, chunk_s):
    """Index arrays of consecutive blocks of one segment spanning about ``chunk_s`` seconds."""
    out, cur = [], []
    for k in range(len(seg)):
        if cur and (seg[k] != seg[cur[0]] or t[k] - t[cur[0]] >= chunk_s):
            out.append(cur)
            cur = []
        cur.append(k)
    if cur:
        out.append(cur)
    # a short tail joins its predecessor of the same segment
    merged = []
    for c in out:
        if merged and len(c) < max(2, len(merged[-1]) // 2) and seg[c[0]] == seg[merged[-1][0]]:
            merged[-1] = merged[-1] + c
        else:
            merged.append(c)
    return [np.asarray(c) for c in merged]


def _ar1(r):
    if len(r) < 4 or not np.any(r):
        return 0.0
    rho = float(np.dot(r[:-1], r[1:]) / np.dot(r, r))
    return float(np.clip(rho, 0.0, 0.95))


def _cv(tc, uc, yc, w, gravity, scale_axes, orders):
    """Pooled, normalised leave-one-chunk-out CV errors per order.

    Chunks, not blocks, are left out: blocks of one chunk share the sensor's
    slow bias wander, so leaving out a block whose neighbours stay in would
    reward a polynomial that follows the wander. The chunks at the two ends
    of the range are not scored (a cubic extrapolated past the data says
    nothing about the order). Returns ``{order: (mean, standard error)}``.
    """
    n = len(tc)
    scored = np.ones(n, dtype=bool)
    if n > 4:
        scored[np.argmin(tc)] = scored[np.argmax(tc)] = False
    top = max(orders)
    norm = []
    sw = np.sqrt(w)
    for i in range(6):
        x, _ = _design(tc, uc, i % 3, top, gravity, i < 3, scale_axes)
        coef, *_ = np.linalg.lstsq(x * sw[:, None], yc[:, i] * sw, rcond=None)
        r = (yc[:, i] - x @ coef) * sw
        norm.append(max(float(r @ r) / max(n - x.shape[1], 1), 1e-30))
    per_order = {}
    for p in orders:
        err = np.zeros(n)
        for i in range(6):
            x, _ = _design(tc, uc, i % 3, p, gravity, i < 3, scale_axes)
            for k in np.flatnonzero(scored):
                tr = np.arange(n) != k
                coef, *_ = np.linalg.lstsq(x[tr] * sw[tr, None], yc[tr, i] * sw[tr], rcond=None)
                err[k] += (yc[k, i] - x[k] @ coef) ** 2 * w[k] / norm[i]
        e = err[scored] / 6.0
        per_order[p] = (float(e.mean()), float(e.std(ddof=1) / np.sqrt(len(e))) if len(e) > 1 else 0.0)
    return per_order


def _direction(T, thr=0.1):
    """+1 warming, -1 cooling for each block (the sign of the last change > thr)."""
    d = np.zeros(len(T))
    last, ref = 0.0, T[0] if len(T) else 0.0
    for k in range(len(T)):
        if abs(T[k] - ref) > thr:
            last = np.sign(T[k] - ref)
            ref = T[k]
        d[k] = last
    return d


# --------------------------------------------------------------------------- fit
# long: the whole fit in one reading order (segments -> blocks -> order selection -> uncertainty -> checks); it is
# being extended in parallel (gyro scale against temperature, issue 16), so it is split after that lands.
def fit_thermal(segments, rate_hz: float, *, reference_c: float | None = None, block_s: float = 10.0,
                chunk_s: float = 1200.0, max_order: int = MAX_ORDER, order: int | None = None, gravity: float = G0,
                still_accel: float = 0.05, still_gyro: float = 0.02, max_rate_c_min: float = 1.0,
                min_range_c: float = MIN_RANGE_C) -> ThermalFit:
    """Fit bias(T) (and scale(T) where opposite faces allow) per axis.

    Parameters
    ----------
    segments : list of ThermalSegment
        Captures at rest with one temperature per sample.
    rate_hz : float
        Sample rate.
    reference_c : float, optional
        T0 of the polynomials; default the middle of the range (rounded to 0.1 C).
    block_s : float
        Averaging block length (s) for cross-validation and the checks.
    chunk_s : float
        Length (s) of the chunks whose means are fitted; their variance is
        pooled from half-chunk differences (pure error) and the lack of fit.
    max_order : int
        Highest order tried by cross-validation (<= 3).
    order : int, optional
        Force this order instead of cross-validating.
    still_accel, still_gyro : float
        Largest in-block standard deviation of a still unit (m/s^2, rad/s).
    max_rate_c_min : float
        Largest temperature rate (C/min) for the sensor to follow its own
        temperature sensor without lag.
    """
    if not segments:
        raise InputError("segments", "no segments; give at least one capture at rest with its temperatures")
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise InputError("rate_hz", f"{rate_hz} is not a sample rate; give a positive number of Hz")
    if not 0 <= max_order <= MAX_ORDER:
        raise InputError("max_order", f"{max_order} is outside 0..{MAX_ORDER} (the firmwares' limit)")
    segs = []
    for k, s in enumerate(segments):
        x = np.asarray(s.samples, dtype=float)
        t = np.asarray(s.temperature_c, dtype=float).ravel()
        if s.face not in FACE_UP:
            raise InputError(f"segments[{k}].face", f"{s.face!r} is not a face; use one of {' '.join(FACE_UP)}")
        if x.ndim != 2 or x.shape[1] != 6:
            raise InputError(f"segments[{k}].samples", "each sample needs 6 values [ax, ay, az, gx, gy, gz]")
        if t.shape[0] != x.shape[0]:
            raise InputError(f"segments[{k}].temperature_c",
                             f"{t.shape[0]} temperatures for {x.shape[0]} samples; give one per sample")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(t))):
            raise InputError(f"segments[{k}]", "contains NaN or infinite values; retake or remove them")
        if x.shape[0] < 2:
            raise InputError(f"segments[{k}].samples", "fewer than 2 samples")
        segs.append(ThermalSegment(x, t, s.face))

    blk = _blocks(segs, rate_hz, block_s)
    T, up = blk["T"], blk["up"]
    n = len(T)
    if n < 2:
        # Each block is one point of bias(T): fewer than two cannot give a curve.
        raise InputError("segments", f"{n} block(s) of {block_s:g} s in all; capture longer segments (at least two "
                                     f"blocks of {block_s:g} s at rest) or choose shorter blocks (block_s)")
    tmin, tmax = float(min(s.temperature_c.min() for s in segs)), float(max(s.temperature_c.max() for s in segs))
    t0 = float(np.round((tmin + tmax) / 2.0, 1)) if reference_c is None else float(reference_c)
    dt = T - t0
    scale_axes = [j for j in range(3) if up[:, j].max() > 0.5 and up[:, j].min() < -0.5]
    ys = blk["mean"].copy()
    ys[:, :3] -= gravity * up
    n_extra = len(scale_axes) * 2
    need = lambda p: p + 1 + n_extra + (p if scale_axes else 0) + 2  # noqa: E731
    if n < need(0):
        raise InputError("segments", f"{n} blocks of {block_s:g} s is too little data; capture at least "
                         f"{need(1) * block_s:g} s over the temperature range")
    checks = []
    span = tmax - tmin
    checks.append(Check("range", span >= min_range_c,
                        f"temperature range {tmin:.1f}..{tmax:.1f} C spans {span:.1f} C "
                        f"({'>=' if span >= min_range_c else '<'} {min_range_c:g} C needed)",
                        value=span, limit=min_range_c))
    chunk = _chunks(blk["seg"], blk["t"], chunk_s)
    top = max([p for p in range(max_order + 1) if n >= need(p)] + [0]) if order is None else int(order)
    rms, rhos, resid = np.zeros(6), np.zeros(6), []
    scale_poly = [None, None, None]
    # pure error: half-chunk differences of the block residuals, pooled per triad
    pure = []
    for i in range(6):
        x, _ = _design(dt, up, i % 3, top, gravity, i < 3, scale_axes)
        _, r = _ols(x, ys[:, i])
        resid.append(r)
        rhos[i] = _ar1(r)
    resid = np.array(resid).T
    for tri in (slice(0, 3), slice(3, 6)):
        num_h = num_q = 0.0
        dof = dof_q = 0
        for idx in chunk:
            if len(idx) < 2:
                continue
            h = len(idx) // 2
            d = resid[idx[:h], tri].mean(axis=0) - resid[idx[h:2 * h], tri].mean(axis=0)
            num_h += float(np.sum(d ** 2 / 4.0 * (2 * h)))  # as the variance of a one-block mean
            dof += d.size
            q = h // 2
            if q >= 1:
                for half in (idx[:h], idx[h:2 * h]):
                    dq = resid[half[:q], tri].mean(axis=0) - resid[half[q:2 * q], tri].mean(axis=0)
                    num_q += float(np.sum(dq ** 2 / 4.0 * (2 * q)))
                    dof_q += dq.size
        v_h = num_h / dof if dof else 0.0
        v_q = num_q / dof_q if dof_q else 0.0
        # Correlated (Gauss-Markov) noise averages down more slowly than white noise: the
        # ratio of the half- and quarter-scale estimates (1 for white noise) extends the
        # same slope one octave to the whole chunk (clipped to white .. flat).
        ratio = float(np.clip(v_h / v_q, 1.0, 2.0)) if v_q > 0 else 1.0
        pure.append((v_h * ratio, dof))
    nb = np.array([len(idx) for idx in chunk], dtype=float)
    tc = np.array([T[idx].mean() for idx in chunk]) - t0
    uc = np.array([up[idx].mean(axis=0) for idx in chunk])
    yc = np.array([ys[idx].mean(axis=0) for idx in chunk])
    if order is None:
        orders = [p for p in range(max_order + 1) if len(tc) - 1 >= need(p) - 2 and (span > 0 or p == 0)]
        if not orders:
            raise InputError("segments", f"{len(tc)} chunk(s) of about {chunk_s:g} s is too little data to "
                             "choose the order (at least 2 are needed); capture longer (or over more setpoints) or choose "
                             "shorter chunks (chunk_s)")
        cv = _cv(tc, uc, yc, nb, gravity, scale_axes, orders)
        best = min(cv, key=lambda p: cv[p][0])
        chosen = min(p for p in orders if cv[p][0] <= cv[best][0] + cv[best][1])
        cv_scores = {p: v[0] for p, v in cv.items()}
    else:
        if not 0 <= order <= MAX_ORDER:
            raise InputError("order", f"{order} is outside 0..{MAX_ORDER}")
        if len(tc) < need(order) - 2:
            raise InputError("order", f"order {order} needs at least {need(order) - 2} chunks of about "
                             f"{chunk_s:g} s; {len(tc)} given")
        chosen, cv_scores = int(order), {}
    p1 = chosen + 1
    polys, covs = np.zeros((6, p1)), np.zeros((6, p1, p1))
    for i in range(6):
        v_pure, dof_pure = pure[0] if i < 3 else pure[1]
        x, names = _design(tc, uc, i % 3, chosen, gravity, i < 3, scale_axes)
        w = nb  # chunk-mean variance is v / n_blocks
        xw = x * np.sqrt(w)[:, None]
        coef, *_ = np.linalg.lstsq(xw, yc[:, i] * np.sqrt(w), rcond=None)
        rc = (yc[:, i] - x @ coef) * np.sqrt(w)
        dof_lof = len(tc) - x.shape[1]
        # pooled pure error and lack of fit (both estimate v under the model)
        if dof_lof > 0:
            v = (v_pure * dof_pure + float(rc @ rc)) / (dof_pure + dof_lof)
        else:
            v = v_pure
        cov = v * np.linalg.pinv(xw.T @ xw)
        polys[i] = coef[:p1]
        covs[i] = cov[:p1, :p1]
        rms[i] = float(np.sqrt(np.mean(resid[:, i] ** 2)))
        if i < 3 and i in scale_axes:
            sp = np.zeros(p1)
            sp[0] = 1.0 + coef[names.index(("matrix", i))]
            for k in range(1, p1):
                sp[k] = coef[names.index(("scale", k))]
            scale_poly[i] = sp

    # stillness and gravity
    sa, sg = blk["std"][:, :3].max(), blk["std"][:, 3:].max()
    checks.append(Check("stillness", bool(sa <= still_accel and sg <= still_gyro),
                        f"largest spread within a {block_s:g} s block: accel {sa:.4f} m/s^2 (limit {still_accel:g}), "
                        f"gyro {sg:.4f} rad/s (limit {still_gyro:g}); the unit must rest while the temperature changes",
                        value=float(max(sa / still_accel, sg / still_gyro)), limit=1.0))
    gnorm = np.linalg.norm(blk["mean"][:, :3], axis=1)
    worst = float(np.max(np.abs(gnorm / gravity - 1.0)))
    # 10 %: room for a MEMS bias of a few tens of mg; catches wrong units and a unit in motion
    checks.append(Check("gravity", worst <= 0.10,
                        f"accelerometer magnitude within {worst * 100:.2f} % of gravity (limit 10 %); otherwise check "
                        "the accelerometer units and that the unit rests", value=worst, limit=0.10))
    rate = float(np.max(np.abs(blk["rate"]))) * 60.0
    checks.append(Check("temperature_rate", rate <= max_rate_c_min,
                        f"fastest temperature change {rate:.2f} C/min (limit {max_rate_c_min:g} C/min); faster "
                        "ramps let the sensor lag its temperature sensor", value=rate, limit=max_rate_c_min,
                        severity="warning"))
    z = np.abs(resid) / np.maximum(rms, 1e-30)
    zmax = float(z.max()) if z.size else 0.0
    checks.append(Check("residuals", zmax <= 5.0,
                        f"largest block residual {zmax:.1f} sigma of order {chosen} (limit 5); a larger one means "
                        "a step (a knock, a moved unit) or a model too low", value=zmax, limit=5.0,
                        severity="warning"))

    # hysteresis: warming vs cooling blocks, same order
    direction = _direction(T)
    hyst = None
    up_sel, dn_sel = direction > 0, direction < 0
    if up_sel.sum() >= need(chosen) and dn_sel.sum() >= need(chosen):
        lo = max(T[up_sel].min(), T[dn_sel].min())
        hi = min(T[up_sel].max(), T[dn_sel].max())
        if hi > lo:
            grid = np.linspace(lo, hi, 21) - t0
            diffs, sig = [], []
            for i in range(6):
                curves, vars_ = [], []
                for sel in (up_sel, dn_sel):
                    x, _ = _design(dt[sel], up[sel], i % 3, chosen, gravity, i < 3, [a for a in scale_axes])
                    coef, r = _ols(x, ys[sel, i])
                    dof = max(sel.sum() - x.shape[1], 1)
                    rho = _ar1(r)
                    cov = float(r @ r) / dof * (1 + rho) / (1 - rho) * np.linalg.pinv(x.T @ x)
                    g = grid[:, None] ** np.arange(p1)[None, :]
                    curves.append(g @ coef[:p1])
                    vars_.append(np.einsum("nk,kl,nl->n", g, cov[:p1, :p1], g))
                d = curves[0] - curves[1]
                k = int(np.argmax(np.abs(d)))
                diffs.append(float(d[k]))
                sig.append(float(np.sqrt(vars_[0][k] + vars_[1][k])))
            hyst = {"overlap_c": [float(lo), float(hi)], "max_difference": diffs, "sigma": sig,
                    "channels": list(CHANNELS)}
            ratio = max(abs(d) / max(s, 1e-30) for d, s in zip(diffs, sig))
            checks.append(Check("hysteresis", ratio <= 3.0,
                                f"warming and cooling curves differ by at most {ratio:.1f} sigma over "
                                f"{lo:.1f}..{hi:.1f} C (limit 3); larger means the sensor lags its temperature "
                                "sensor: soak longer or ramp slower", value=ratio, limit=3.0, severity="warning"))
    checks.append(Check("order", True, f"order {chosen} chosen by cross-validation" if cv_scores
                        else f"order {chosen} as requested", value=float(chosen), limit=float(MAX_ORDER)))

    blocks = {"temperature_c": T.tolist(), "t": blk["t"].tolist(),
              "bias": ys.tolist(), "direction": direction.tolist()}
    return ThermalFit(
        reference_c=t0, range_c=(tmin, tmax), order=chosen,
        accel_bias_poly=polys[:3], gyro_bias_poly=polys[3:],
        accel_bias_cov=covs[:3], gyro_bias_cov=covs[3:],
        accel_scale_poly=scale_poly, residual_rms=rms, rho=rhos, cv_scores=cv_scores,
        hysteresis=hyst, checks=checks, blocks=blocks)
