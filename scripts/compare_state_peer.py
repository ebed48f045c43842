#!/usr/bin/env python3
"""Compare Pinpoint's attitude filter with a peer filter on the same sensor logs.

Runs `pinpoint bench state --json --runs N --log-dir DIR`, then replays every run's logs
(DIR/run_000, DIR/run_001, ...) through a peer attitude filter, measures both filters' attitude
error with the same code from the same truth, and prints one JSON object with both errors and
both speeds (goal of issue 4: our error <= the peer's, at >= 10x its speed).

Usage:
    python3 scripts/compare_state_peer.py [--pinpoint PATH] [--runs N (40)] [--seed S] [--keep DIR]
    python3 scripts/compare_state_peer.py --logs DIR [--pinpoint-json FILE]   (re-analysis)

The peer runs in the venv made by scripts/peer-venv.sh (.venv-peer at the repository root);
started from another Python, this script re-runs itself there.

The peer
--------
filterpy's `filterpy.kalman.ExtendedKalmanFilter`, used as a multiplicative EKF (MEKF): the
filterpy object holds the 6-dim error state [dtheta (body-frame small angle), dbias] and its
covariance; the nominal quaternion (Hamilton, scalar first, body -> map) and gyro bias are kept
beside it and the error state is folded into them after every update (q <- q * exp(dtheta),
b <- b + dbias, P <- G P G^T, x <- 0). filterpy's own `predict()` (x = F x, P = F P F^T + Q)
and `update()` (gain, innovation, Joseph form) do all the covariance work.

Why this peer: it is the standard spacecraft attitude estimator (Lefferts, Markley & Shuster)
built on a widely used Python Kalman library, with the same measurement types we use, so the
comparison is between implementations of the best-known EKF for this problem rather than a
strawman. `ahrs.filters.EKF` (also installable) was not chosen: it is an additive-quaternion EKF
driven by accelerometer (gravity) and magnetometer references with no gyro bias state and no way
to take a full star-tracker attitude, so it could not use the star fixes fairly. A 7-state
additive quaternion EKF on filterpy was not chosen either: its covariance is singular along the
quaternion norm and it is known to be worse than the MEKF, which would flatter us.

Tuning, from meta.json only (the numbers our filter is given):
- gyro: omega_meas = omega + b + n; angle random walk sigma_v^2 = gyro_sigma^2 * imu_period;
  bias random walk sigma_u = gyro_bias_instability * sqrt(2 / gyro_bias_tau) (the drive of
  the Gauss-Markov drift; a random walk, so the constant turn-on part is not pulled to zero);
  Farrenkopf discrete process noise Q11 = (sigma_v^2 dt + sigma_u^2 dt^3/3) I,
  Q12 = -sigma_u^2 dt^2/2 I, Q22 = sigma_u^2 dt I; initial bias sigma =
  hypot(turn_on, instability).
- propagation: q <- q * exp((omega_meas - b) dt) with the exact error transition
  Phi = [[exp(-[w x] dt), -J], [0, I]], J = integral_0^dt exp(-[w x] s) ds in closed form.
  The rate over an IMU interval is the mean of its two end samples (--gyro-integration
  trapezoid, as our estimator does), or the newest sample (current).
- star fix: residual log(q^-1 * q_meas) (body frame, sign-safe), H = [I 0], R = sigma^2 I with
  sigma from star.csv; the first fix initialises the attitude (P_att = sigma^2 I, b = 0).
- sun vector: the measured body vector m projected on a basis E of the tangent plane at the
  prediction p = R(q)^T s_map: z = E^T m, H = [E^T [p x], 0], R = sun_sigma^2 I_2.
- no innovation gate (the logs carry no outliers; a 99.99 % gate changes nothing there).

Event order: on each IMU sample the filter propagates to that sample's time, then applies the
star fixes and sun vectors stamped at or before it (those between two samples go to the state
of the newer sample before them, as our estimator does: "an update at time t applies to the
state of the newest IMU sample"). --measurement-order before-imu instead applies the fixes
stamped in (t_prev, t] before propagating to t. The estimate at every IMU time is recorded after
everything stamped up to that time.

Speed: only the filter loop is timed (time.perf_counter_ns around it, not CSV parsing nor the
error metric); ns_per_imu_step = loop time / IMU samples, all runs pooled, updates amortised.
It is Python driving numpy on 6x6 matrices, as a filterpy user would run it.

Error metric (one function for both filters): e = log(q_est^-1 * q_true), a body-frame rotation
vector, at every IMU time with t >= settle_s; per-axis RMS over all runs pooled, worst axis in
degrees. attitude_err_deg_1sigma counts the samples outside the star tracker outage
meta.outage_s = [t0, t1) (as `pinpoint bench state` does), attitude_err_outage_deg_1sigma those
inside it, attitude_err_all_deg_1sigma all of them. Our figures are computed from pinpoint.csv;
our speed is the bench's attitude_ns_per_imu_step.

goal_met: error ratio <= 1 + ERROR_RATIO_TOLERANCE (1e-9) and speed ratio >= 10. The two filters
implement the same estimator with the same tuning, so on the same logs their errors agree to
rounding (a ratio of 1 +- 1e-12 is measured); the tolerance keeps rounding from deciding the
verdict, and is far below any real difference in accuracy.

Exit status: 0 when the comparison ran (whatever goal_met says), 2 on an expected problem (a
missing binary, venv or file; a malformed log), with a one-line message and no traceback.
"""

import argparse
import contextlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
VENV_PYTHON = REPO / ".venv-peer" / "bin" / "python"
BUILD_HINT = "cargo build --release -p pinpoint-client"
VENV_HINT = "scripts/peer-venv.sh"
META_KEYS = (
    "imu_period_s",
    "gyro_sigma_rad_s",
    "gyro_turn_on_bias_rad_s",
    "gyro_bias_instability_rad_s",
    "gyro_bias_tau_s",
    "sun_sigma_rad",
    "sun_direction_map",
    "outage_s",
    "settle_s",
)
# Timestamps closer than this are the same instant, s.
SAME_TIME_S = 1e-6
ERROR_RATIO_TOLERANCE = 1e-9


class Fail(Exception):
    """An expected problem: reported as one line, no traceback."""


# ----------------------------------------------------------------------------------------------
# Environment


def ensure_peer_python():
    """Makes sure numpy and filterpy import, re-running this script in .venv-peer if needed."""
    try:
        import filterpy.kalman  # noqa: F401
        import numpy  # noqa: F401

        return
    except ImportError:
        pass
    if os.environ.get("PINPOINT_PEER_REEXEC") == "1" or not VENV_PYTHON.exists():
        raise Fail(
            f"numpy and filterpy are not importable and there is no usable peer venv at "
            f"{VENV_PYTHON.parent.parent}; create it with: {VENV_HINT}"
        )
    env = dict(os.environ, PINPOINT_PEER_REEXEC="1")
    try:
        os.execve(str(VENV_PYTHON), [str(VENV_PYTHON), str(Path(__file__).resolve()), *sys.argv[1:]], env)
    except OSError as e:
        raise Fail(f"cannot start {VENV_PYTHON} ({e}); recreate the venv with: {VENV_HINT}")


# ----------------------------------------------------------------------------------------------
# Quaternion helpers (Hamilton, scalar first)


def qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def qexp(vx, vy, vz):
    """exp of a rotation vector (rad) as a unit quaternion."""
    a = math.sqrt(vx * vx + vy * vy + vz * vz)
    if a < 1e-9:
        s = 0.5 - a * a / 48.0
        c = 1.0 - a * a / 8.0
    else:
        s = math.sin(0.5 * a) / a
        c = math.cos(0.5 * a)
    return (c, vx * s, vy * s, vz * s)


def qlog(q):
    """Rotation vector of a unit quaternion, the short way round."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        k = 2.0
    else:
        k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


def qnormalize(q):
    w, x, y, z = q
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return (w * n, x * n, y * n, z * n)


def qconj(q):
    return (q[0], -q[1], -q[2], -q[3])


def rot_matrix(q):
    """R(q), body -> map, as nested tuples."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def cross(a, b):
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


# ----------------------------------------------------------------------------------------------
# The peer: an MEKF on filterpy.kalman.ExtendedKalmanFilter


class FilterpyMekf:
    """Quaternion + gyro-bias MEKF whose covariance algebra is filterpy's EKF."""

    def __init__(self, meta):
        import numpy as np
        from filterpy.kalman import ExtendedKalmanFilter

        self.np = np
        self.ekf = ExtendedKalmanFilter(dim_x=6, dim_z=3)
        self.ekf.x = np.zeros((6, 1))
        period = float(meta["imu_period_s"])
        self.sv2 = float(meta["gyro_sigma_rad_s"]) ** 2 * period
        self.su2 = float(meta["gyro_bias_instability_rad_s"]) ** 2 * 2.0 / float(meta["gyro_bias_tau_s"])
        self.bias_sigma0 = math.hypot(
            float(meta["gyro_turn_on_bias_rad_s"]), float(meta["gyro_bias_instability_rad_s"])
        )
        s = [float(v) for v in meta["sun_direction_map"]]
        n = math.sqrt(sum(v * v for v in s))
        self.sun_map = (s[0] / n, s[1] / n, s[2] / n)
        self.sun_r = np.eye(2) * float(meta["sun_sigma_rad"]) ** 2
        self.q = None  # nominal attitude, None until the first star fix
        self.b = (0.0, 0.0, 0.0)
        self.F = np.eye(6)
        self.q_cache = {}
        self.h_star = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.eye3 = np.eye(3)

    def initialised(self):
        return self.q is not None

    def _process_noise(self, dt):
        key = round(dt, 12)
        q = self.q_cache.get(key)
        if q is None:
            np = self.np
            q11 = self.sv2 * dt + self.su2 * dt**3 / 3.0
            q12 = -self.su2 * dt**2 / 2.0
            q22 = self.su2 * dt
            i3 = np.eye(3)
            q = np.block([[q11 * i3, q12 * i3], [q12 * i3, q22 * i3]])
            if len(self.q_cache) < 64:
                self.q_cache[key] = q
        return q

    def propagate(self, wx, wy, wz, dt):
        bx, by, bz = self.b
        ox, oy, oz = wx - bx, wy - by, wz - bz
        dq = qexp(ox * dt, oy * dt, oz * dt)
        self.q = qnormalize(qmul(self.q, dq))
        # Phi = [[R(dq)^T, -J], [0, I]],  J = dt I - c1 [w x] + c2 [w x]^2.
        w2 = ox * ox + oy * oy + oz * oz
        a2 = w2 * dt * dt
        if a2 < 1e-6:
            c1 = dt * dt * (0.5 - a2 / 24.0)
            c2 = dt**3 * (1.0 / 6.0 - a2 / 120.0)
        else:
            w = math.sqrt(w2)
            a = w * dt
            c1 = (1.0 - math.cos(a)) / w2
            c2 = (a - math.sin(a)) / (w2 * w)
        # -J = -dt I + c1 [w x] - c2 [w x]^2, with [w x]^2 = w w^T - |w|^2 I.
        d = -dt + c2 * w2
        c1x, c1y, c1z = c1 * ox, c1 * oy, c1 * oz
        c2x, c2y, c2z = c2 * ox, c2 * oy, c2 * oz
        r = rot_matrix(dq)
        f = self.F
        f[0:3, :] = (
            (r[0][0], r[1][0], r[2][0], d - c2x * ox, -c1z - c2x * oy, c1y - c2x * oz),
            (r[0][1], r[1][1], r[2][1], c1z - c2y * ox, d - c2y * oy, -c1x - c2y * oz),
            (r[0][2], r[1][2], r[2][2], -c1y - c2z * ox, c1x - c2z * oy, d - c2z * oz),
        )
        ekf = self.ekf
        ekf.F = f
        ekf.Q = self._process_noise(dt)
        ekf.predict()

    def _reset(self):
        ekf = self.ekf
        x = ekf.x
        tx, ty, tz = float(x[0, 0]), float(x[1, 0]), float(x[2, 0])
        self.q = qnormalize(qmul(self.q, qexp(tx, ty, tz)))
        b = self.b
        self.b = (b[0] + float(x[3, 0]), b[1] + float(x[4, 0]), b[2] + float(x[5, 0]))
        g = self.np.eye(6)
        g[0, 1], g[0, 2] = 0.5 * tz, -0.5 * ty
        g[1, 0], g[1, 2] = -0.5 * tz, 0.5 * tx
        g[2, 0], g[2, 1] = 0.5 * ty, -0.5 * tx
        ekf.P = g @ ekf.P @ g.T
        x[:] = 0.0

    def star(self, q_meas, sigma):
        np = self.np
        if self.q is None:
            self.q = qnormalize(q_meas)
            self.b = (0.0, 0.0, 0.0)
            self.ekf.P = np.diag([sigma * sigma] * 3 + [self.bias_sigma0**2] * 3)
            self.ekf.x[:] = 0.0
            return
        r = qlog(qmul(qconj(self.q), q_meas))
        z = np.array([[r[0]], [r[1]], [r[2]]])
        h = self.h_star
        self.ekf.update(z, lambda x: h, lambda x: h @ x, R=self.eye3 * (sigma * sigma))
        self._reset()

    def sun(self, m):
        if self.q is None:
            return
        np = self.np
        r = rot_matrix(self.q)
        s = self.sun_map
        p = tuple(r[0][i] * s[0] + r[1][i] * s[1] + r[2][i] * s[2] for i in range(3))
        # Tangent basis at p: e1 = p x (axis least aligned with p), e2 = p x e1.
        ax = min(range(3), key=lambda i: abs(p[i]))
        u = [0.0, 0.0, 0.0]
        u[ax] = 1.0
        e1 = cross(p, u)
        n = math.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
        e1 = (e1[0] / n, e1[1] / n, e1[2] / n)
        e2 = cross(p, e1)
        z = np.array([[e1[0] * m[0] + e1[1] * m[1] + e1[2] * m[2]], [e2[0] * m[0] + e2[1] * m[1] + e2[2] * m[2]]])
        r1, r2 = cross(e1, p), cross(e2, p)
        h = np.array([[r1[0], r1[1], r1[2], 0.0, 0.0, 0.0], [r2[0], r2[1], r2[2], 0.0, 0.0, 0.0]])
        self.ekf.update(z, lambda x: h, lambda x: h @ x, R=self.sun_r)
        self._reset()


def run_peer(log, gyro_integration, measurement_order):
    """Replays one run through the peer; returns (estimates Nx4 array, loop time ns)."""
    import numpy as np

    imu_t = log["imu_t"].tolist()
    imu_w = log["imu_w"].tolist()
    events = [(t, 0, (q[0], q[1], q[2], q[3]), s) for t, q, s in zip(log["star_t"].tolist(), log["star_q"].tolist(), log["star_sigma"].tolist())]
    events += [(t, 1, tuple(m), None) for t, m in zip(log["sun_t"].tolist(), log["sun_m"].tolist())]
    events.sort(key=lambda e: (e[0], e[1]))
    events.append((math.inf, 9, None, None))
    peer = FilterpyMekf(log["meta"])
    out = [None] * len(imu_t)
    before = measurement_order == "before-imu"
    trapezoid = gyro_integration == "trapezoid"

    t0 = time.perf_counter_ns()
    e = 0
    prev_t = None
    prev_w = None
    for k in range(len(imu_t)):
        t = imu_t[k]
        w = imu_w[k]
        # Fixes stamped before this sample (between the previous one and it) go to the state of
        # the previous sample; with before-imu, also the ones stamped at this sample.
        limit = t + SAME_TIME_S if before else t - SAME_TIME_S
        while events[e][0] <= limit:
            ev = events[e]
            if ev[1] == 0:
                peer.star(ev[2], ev[3])
            else:
                peer.sun(ev[2])
            e += 1
        if prev_t is not None and peer.initialised():
            dt = t - prev_t
            if dt > 0.0:
                if trapezoid:
                    peer.propagate(0.5 * (prev_w[0] + w[0]), 0.5 * (prev_w[1] + w[1]), 0.5 * (prev_w[2] + w[2]), dt)
                else:
                    peer.propagate(w[0], w[1], w[2], dt)
        prev_t, prev_w = t, w
        if not before:
            limit = t + SAME_TIME_S
            while events[e][0] <= limit:
                ev = events[e]
                if ev[1] == 0:
                    peer.star(ev[2], ev[3])
                else:
                    peer.sun(ev[2])
                e += 1
        out[k] = peer.q
    elapsed = time.perf_counter_ns() - t0

    est = np.array([(q if q is not None else (math.nan,) * 4) for q in out], dtype=float)
    return est, elapsed


# ----------------------------------------------------------------------------------------------
# Logs


def read_csv(path, columns):
    """The named columns of a CSV file with a header line, as a float array (rows x columns)."""
    import numpy as np

    if not path.is_file():
        raise Fail(f"missing log file {path}")
    try:
        with open(path, newline="") as fh:
            header = fh.readline().strip().split(",")
            names = [h.strip() for h in header]
            missing = [c for c in columns if c not in names]
            if missing:
                raise Fail(f"{path}: header lacks column(s) {', '.join(missing)} (has {', '.join(names)})")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                data = np.loadtxt(fh, delimiter=",", ndmin=2)
    except ValueError as e:
        raise Fail(f"{path}: cannot parse as numbers ({e})")
    except OSError as e:
        raise Fail(f"cannot read {path}: {e}")
    if data.size == 0:
        return np.zeros((0, len(columns)))
    if data.shape[1] != len(names):
        raise Fail(f"{path}: rows have {data.shape[1]} fields, the header {len(names)}")
    return data[:, [names.index(c) for c in columns]]


def read_run(run_dir):
    import numpy as np

    meta_path = run_dir / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise Fail(f"missing log file {meta_path}")
    except (OSError, ValueError) as e:
        raise Fail(f"cannot read {meta_path}: {e}")
    if not isinstance(meta, dict):
        raise Fail(f"{meta_path} is not a JSON object")
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise Fail(f"{meta_path} lacks {', '.join(missing)}")
    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    for key in META_KEYS:
        value = meta[key]
        if key in ("sun_direction_map", "outage_s"):
            n = 3 if key == "sun_direction_map" else 2
            if not (isinstance(value, list) and len(value) == n and all(number(v) for v in value)):
                raise Fail(f"{meta_path}: {key} must be a list of {n} numbers, got {json.dumps(value)}")
        elif key in ("settle_s", "gyro_turn_on_bias_rad_s"):
            if not number(value):
                raise Fail(f"{meta_path}: {key} must be a finite number, got {json.dumps(value)}")
        elif not (number(value) and value > 0):
            raise Fail(f"{meta_path}: {key} must be a finite positive number, got {json.dumps(value)}")
    imu = read_csv(run_dir / "imu.csv", ["t_s", "wx", "wy", "wz"])
    star = read_csv(run_dir / "star.csv", ["t_s", "qw", "qx", "qy", "qz", "sigma_rad"])
    sun = read_csv(run_dir / "sun.csv", ["t_s", "sx", "sy", "sz"])
    truth = read_csv(run_dir / "truth.csv", ["t_s", "qw", "qx", "qy", "qz"])
    ours = read_csv(run_dir / "pinpoint.csv", ["t_s", "qw", "qx", "qy", "qz"])
    if len(imu) == 0:
        raise Fail(f"{run_dir / 'imu.csv'} has no samples")
    # What our filter refuses as invalid input, the peer does not see either.
    star_ok = (
        np.isfinite(star).all(axis=1)
        & (np.abs(np.linalg.norm(star[:, 1:5], axis=1) - 1.0) <= 1e-6)
        & (star[:, 5] >= 1e-9)
        & (star[:, 5] <= math.pi)
    )
    sun_ok = np.isfinite(sun).all(axis=1) & (np.linalg.norm(sun[:, 1:4], axis=1) > 0.0)
    imu_ok = np.isfinite(imu).all(axis=1)
    rejected = int((~star_ok).sum() + (~sun_ok).sum() + (~imu_ok).sum())
    star, sun, imu = star[star_ok], sun[sun_ok], imu[imu_ok]
    return {
        "dir": run_dir,
        "meta": meta,
        "rejected_inputs": rejected,
        "imu_t": imu[:, 0],
        "imu_w": imu[:, 1:4],
        "star_t": star[:, 0],
        "star_q": star[:, 1:5],
        "star_sigma": star[:, 5],
        "sun_t": sun[:, 0],
        "sun_m": sun[:, 1:4] / np.linalg.norm(sun[:, 1:4], axis=1, keepdims=True).clip(1e-300),
        "truth_t": truth[:, 0],
        "truth_q": truth[:, 1:5],
        "ours_t": ours[:, 0],
        "ours_q": ours[:, 1:5],
    }


def run_dirs(log_dir):
    if not log_dir.is_dir():
        raise Fail(f"log directory {log_dir} does not exist")
    dirs = sorted(p for p in log_dir.iterdir() if p.is_dir() and p.name.startswith("run_"))
    if not dirs:
        raise Fail(f"no run_* folders in {log_dir}")
    return dirs


# ----------------------------------------------------------------------------------------------
# Error metric (the same for both filters)


class ErrorStats:
    """Per-axis sums of squares of the attitude error, pooled over runs."""

    def __init__(self):
        import numpy as np

        self.np = np
        self.sums = {k: np.zeros(3) for k in ("outside", "outage", "all")}
        self.counts = {k: 0 for k in self.sums}
        self.missing = 0

    def add(self, est_t, est_q, truth_t, truth_q, meta):
        """Adds a run: estimates at est_t against the truth at truth_t (matched by time)."""
        np = self.np
        settle = float(meta["settle_s"])
        o0, o1 = (float(v) for v in meta["outage_s"])
        keep = truth_t >= settle - SAME_TIME_S
        tt, tq = truth_t[keep], truth_q[keep]
        # Match each truth time to the estimate at the same time.
        idx = np.searchsorted(est_t, tt - SAME_TIME_S)
        idx = np.clip(idx, 0, max(len(est_t) - 1, 0))
        if len(est_t) == 0:
            self.missing += len(tt)
            return
        matched = np.abs(est_t[idx] - tt) <= SAME_TIME_S
        q = est_q[idx]
        norm = np.linalg.norm(q, axis=1)
        good = matched & np.isfinite(norm) & (np.abs(norm - 1.0) < 1e-3)
        self.missing += int((~good).sum())
        tt, tq, q = tt[good], tq[good], q[good] / norm[good, None]
        e = attitude_error(q, tq)
        inside = (tt >= o0) & (tt < o1)
        for key, mask in (("outside", ~inside), ("outage", inside), ("all", np.ones_like(inside))):
            self.sums[key] += (e[mask] ** 2).sum(axis=0)
            self.counts[key] += int(mask.sum())

    def worst_deg(self, key):
        if self.counts[key] == 0:
            return None
        rms = self.np.sqrt(self.sums[key] / self.counts[key])
        return math.degrees(float(rms.max()))


def attitude_error(q_est, q_true):
    """log(q_est^-1 * q_true) per row, body-frame rotation vectors (rad)."""
    np = __import__("numpy")
    w1, x1, y1, z1 = q_est[:, 0], -q_est[:, 1], -q_est[:, 2], -q_est[:, 3]
    w2, x2, y2, z2 = q_true[:, 0], q_true[:, 1], q_true[:, 2], q_true[:, 3]
    w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    v = np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=1,
    )
    sign = np.where(w < 0.0, -1.0, 1.0)
    w = w * sign
    v = v * sign[:, None]
    s = np.linalg.norm(v, axis=1)
    k = np.where(s > 1e-12, 2.0 * np.arctan2(s, w) / np.maximum(s, 1e-300), 2.0)
    return v * k[:, None]


# ----------------------------------------------------------------------------------------------
# Pinpoint


def run_pinpoint(binary, runs, seed, log_dir):
    if not binary.exists():
        raise Fail(f"pinpoint binary not found at {binary}; build it with: {BUILD_HINT}")
    if not os.access(binary, os.X_OK) or binary.is_dir():
        raise Fail(f"{binary} is not an executable file; build pinpoint with: {BUILD_HINT}")
    cmd = [str(binary), "bench", "state", "--json", "--runs", str(runs), "--log-dir", str(log_dir)]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as e:
        raise Fail(f"cannot run {binary}: {e}; rebuild it with: {BUILD_HINT}")
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-5:]
        raise Fail(
            f"`{' '.join(cmd)}` exited with status {done.returncode}: "
            + (" | ".join(tail) if tail else "no output")
            + f" (is the binary current? {BUILD_HINT})"
        )
    return parse_bench_json(done.stdout, f"the stdout of `{' '.join(cmd)}`")


def parse_bench_json(text, source):
    text = text.strip()
    try:
        value = json.loads(text)
    except ValueError:
        # Tolerate lines printed before the JSON object.
        start = text.find("{")
        try:
            value, _ = json.JSONDecoder().raw_decode(text[start:]) if start >= 0 else (None, 0)
        except ValueError:
            value = None
    if not isinstance(value, dict):
        raise Fail(f"{source} is not a JSON object")
    return value


def finite_or_none(v):
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return float(v)
    return None


# ----------------------------------------------------------------------------------------------


def parse_args(argv):
    p = argparse.ArgumentParser(
        description="Run `pinpoint bench state` and a filterpy MEKF peer on the same logs; "
        "print one JSON object comparing attitude error and speed.",
    )
    p.add_argument("--pinpoint", type=Path, default=None, help="pinpoint binary (default: target/release/pinpoint in the repository)")
    p.add_argument("--runs", type=int, default=None, help="seeded runs (default 40; with --logs: all the runs in DIR)")
    p.add_argument("--seed", type=int, default=None, help="first seed, passed to the bench (default: the bench's)")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR", help="write the logs (and bench.json) to DIR and keep them")
    p.add_argument("--logs", type=Path, default=None, metavar="DIR", help="analyse existing logs in DIR; do not run pinpoint")
    p.add_argument("--pinpoint-json", type=Path, default=None, metavar="FILE", help="with --logs: the bench's JSON (default DIR/bench.json if present)")
    p.add_argument("--gyro-integration", choices=["trapezoid", "current"], default="trapezoid", help="peer: rate over an IMU interval (default: mean of its end samples, as ours)")
    p.add_argument("--measurement-order", choices=["after-imu", "before-imu"], default="after-imu", help="peer: apply fixes stamped at an IMU time after (default) or before propagating to it")
    a = p.parse_args(argv)
    if a.runs is not None and a.runs < 1:
        p.error("--runs must be at least 1")
    if a.logs is not None and (a.keep is not None or a.pinpoint is not None or a.seed is not None):
        p.error("--logs analyses existing logs: it takes no --keep, --pinpoint or --seed")
    if a.pinpoint_json is not None and a.logs is None:
        p.error("--pinpoint-json goes with --logs")
    return a


def logs_and_bench(a, stack):
    """(log dir, its run folders to analyse, the bench JSON or None); runs the bench unless
    --logs. A temporary log dir is removed when `stack` closes."""
    if a.logs is not None:
        log_dir = a.logs
        dirs = run_dirs(log_dir)
        if a.runs is not None:
            if a.runs > len(dirs):
                raise Fail(f"--runs {a.runs} but {log_dir} holds {len(dirs)} runs")
            dirs = dirs[: a.runs]
        json_path = a.pinpoint_json or (log_dir / "bench.json")
        if not json_path.is_file():
            if a.pinpoint_json is not None:
                raise Fail(f"--pinpoint-json {json_path} does not exist")
            return log_dir, dirs, None
        try:
            return log_dir, dirs, parse_bench_json(json_path.read_text(), str(json_path))
        except OSError as e:
            raise Fail(f"cannot read {json_path}: {e}")

    runs = a.runs or 40
    binary = a.pinpoint or (REPO / "target" / "release" / "pinpoint")
    if a.keep is not None:
        log_dir = a.keep
        try:
            log_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise Fail(f"cannot create {log_dir}: {e}")
    else:
        log_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="pinpoint-peer-")))
    bench = run_pinpoint(binary, runs, a.seed, log_dir)
    if a.keep is not None:
        try:
            (log_dir / "bench.json").write_text(json.dumps(bench, indent=1) + "\n")
        except OSError as e:
            raise Fail(f"cannot write {log_dir / 'bench.json'}: {e}")
    dirs = run_dirs(log_dir)[:runs]
    if len(dirs) < runs:
        raise Fail(f"the bench wrote {len(dirs)} run folders in {log_dir}, expected {runs}")
    return log_dir, dirs, bench


def compare(a):
    ensure_peer_python()
    import filterpy

    ours = ErrorStats()
    peer = ErrorStats()
    peer_ns = 0
    peer_steps = 0
    rejected = 0
    with contextlib.ExitStack() as stack:
        log_dir, dirs, bench = logs_and_bench(a, stack)
        for d in dirs:
            log = read_run(d)
            ours.add(log["ours_t"], log["ours_q"], log["truth_t"], log["truth_q"], log["meta"])
            est, ns = run_peer(log, a.gyro_integration, a.measurement_order)
            peer_ns += ns
            peer_steps += len(log["imu_t"])
            rejected += log["rejected_inputs"]
            peer.add(log["imu_t"], est, log["truth_t"], log["truth_q"], log["meta"])

    our_ns = finite_or_none(bench.get("attitude_ns_per_imu_step")) if bench else None
    if bench is not None and our_ns is None:
        raise Fail("the bench JSON has no finite attitude_ns_per_imu_step")
    peer_step_ns = peer_ns / peer_steps
    pp = {
        "attitude_err_deg_1sigma": ours.worst_deg("outside"),
        "attitude_err_outage_deg_1sigma": ours.worst_deg("outage"),
        "attitude_err_all_deg_1sigma": ours.worst_deg("all"),
        "ns_per_imu_step": our_ns,
        "bench_attitude_err_deg_1sigma": finite_or_none(bench.get("attitude_err_deg_1sigma")) if bench else None,
        "samples_missing": ours.missing,
    }
    pe = {
        "name": f"filterpy EKF (filterpy {getattr(filterpy, '__version__', '?')} "
        "ExtendedKalmanFilter as a quaternion + gyro-bias MEKF, Python)",
        "attitude_err_deg_1sigma": peer.worst_deg("outside"),
        "attitude_err_outage_deg_1sigma": peer.worst_deg("outage"),
        "attitude_err_all_deg_1sigma": peer.worst_deg("all"),
        "ns_per_imu_step": peer_step_ns,
        "imu_steps": peer_steps,
        "gyro_integration": a.gyro_integration,
        "measurement_order": a.measurement_order,
        "samples_missing": peer.missing,
        "rejected_inputs": rejected,
    }
    e_ours, e_peer = pp["attitude_err_deg_1sigma"], pe["attitude_err_deg_1sigma"]
    err_ratio = e_ours / e_peer if e_ours is not None and e_peer else None
    speed_ratio = peer_step_ns / our_ns if our_ns else None
    result = {
        "runs": len(dirs),
        "pinpoint": pp,
        "peer": pe,
        "error_ratio_pinpoint_over_peer": err_ratio,
        "speed_ratio_peer_over_pinpoint": speed_ratio,
        "goal_met": bool(
            err_ratio is not None
            and speed_ratio is not None
            and err_ratio <= 1.0 + ERROR_RATIO_TOLERANCE
            and speed_ratio >= 10.0
            and ours.missing == 0
        ),
    }
    if a.keep is not None or a.logs is not None:
        result["log_dir"] = str(log_dir)
    if bench is None:
        result["note"] = "no bench JSON: our speed is unknown, so goal_met is false"
    return result


def main(argv=None):
    a = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        result = compare(a)
    except Fail as e:
        print(f"compare_state_peer: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
