#!/usr/bin/env python3
"""Runs OpenCV's calcOpticalFlowPyrLK beside `pinpoint eval flow` on the same frames and points.

    scripts/peer-venv.sh                                  # .venv-peer with opencv-python-headless
    cargo build --release -p pinpoint-client
    .venv-peer/bin/python scripts/compare_flow_opencv.py --pinpoint target/release/pinpoint
    .venv-peer/bin/python scripts/compare_flow_opencv.py --pinpoint target/release/pinpoint \\
        --pair F0.png F1.png GT.flo                       # any other pair
    .venv-peer/bin/python scripts/compare_flow_opencv.py --points POINTS.csv \\
        --pair F0.png F1.png GT.flo [--out TRACKS.csv]    # OpenCV alone on given points

By default every sequence of ../shared/testdata/flow/middlebury (frame10 -> frame11 with
flow10.flo; Yosemite yos9 -> yos10 with correct_yos.flo) is run. For each pair:

- ours: `pinpoint eval flow F0 F1 GT --grid G --window W --levels L --iterations K --out
  tracks.csv --repeat R --json`. The points are the `x,y` of that CSV.
- OpenCV: the same points (float32), `winSize=(W, W)`, `maxLevel=L-1`, criteria
  `COUNT|EPS, K, 0.01` (its defaults are 30 and 0.01, as ours), `cv2.setNumThreads(1)`, run R
  times; `opencv_ms` is the median. Ours is single-threaded too.

Both are scored the same way: the end-point error against the ground truth at the point's
pixel, over points whose truth is known and whose status is 1. `*_epe_mean_px` is over each
tracker's own tracked points, `common_*` over the points both tracked. `speed_ratio` is
opencv_ms / pinpoint_ms (above 1: ours is faster); both times include building the two
pyramids.

Ours weighs its window's pixels by a Gaussian about the centre (`--window-sigma`, a fraction
of the window's side, default 0.4 as `pinpoint flow`); `--window-sigma 0` weighs them equally,
as OpenCV does: the like-for-like algorithm. `--base-sigma PX` (default 0) is our blur of the
finest pyramid level (`pinpoint eval flow --base-sigma`, off by default as in pinpoint): 0.8 px suits the
simulated descent camera, whose noise is white and texture coarse; Middlebury's frames have
no such noise and fine texture (0.8 px costs Hydrangea 0.43 -> 0.77 px).
`--affine true|false` sets our affine window fit at the finest level (left out: pinpoint's
default, off). `--base-sigma 0 --affine false --window-sigma 0` is OpenCV's algorithm.

With `--fb-px F` (default 1.0; 0 skips it) ours runs a second time with its forward-backward
check (`pinpoint eval flow --fb-px F`): tracks that do not come back within F px are lost.
`pinpoint_fb_epe_mean_px` and `pinpoint_fb_tracked_fraction` are that run's, over its own
tracked points; OpenCV has no such check, so the like-for-like figures are the ones above.

Prints one JSON object per pair, then a summary line with `"summary": true`.

With `--points CSV` (a header with `x` and `y` columns, other columns ignored, so a tracks CSV
of `pinpoint flow` will do) and `--pair`, pinpoint is not run: OpenCV alone tracks those points
(same settings and timing) and one JSON object is printed: `points`, `opencv_ms` (median of
`--runs`), `opencv_runs`, `opencv_tracked`, `scored_points` (truth known), `opencv_epe_mean_px`,
`opencv_epe_median_px`, `opencv_tracked_fraction` (of the scored points), `opencv_version` and
the settings. `--out CSV` also writes OpenCV's tracks as `x,y,u,v,status` (u, v 0 where lost),
in the points' order. `pinpoint bench flow` runs this mode.

Exits with status 2 on bad input, 1 if OpenCV is not importable.
"""

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

try:
    import cv2
    import numpy as np
except ImportError as e:  # pragma: no cover - environment check
    print(f"compare_flow_opencv.py: {e}; run scripts/peer-venv.sh and use .venv-peer/bin/python",
          file=sys.stderr)
    sys.exit(1)

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_DATA = os.path.join(HERE, "..", "..", "shared", "testdata", "flow", "middlebury")


def read_flo(path):
    with open(path, "rb") as f:
        tag = np.frombuffer(f.read(4), np.float32)[0]
        if abs(tag - 202021.25) > 1e-3:
            raise ValueError(f"{path}: not a .flo file (tag {tag})")
        w, h = np.frombuffer(f.read(8), np.int32)
        data = np.frombuffer(f.read(int(w) * int(h) * 8), np.float32).reshape(h, w, 2)
    known = (np.abs(data[..., 0]) <= 1e9) & (np.abs(data[..., 1]) <= 1e9)
    return data, known


def epe(points, flow, status, truth, known):
    """Per-point end-point error where the truth is known and the track good (else NaN)."""
    xs = np.rint(points[:, 0]).astype(int)
    ys = np.rint(points[:, 1]).astype(int)
    h, w = known.shape
    inside = (xs >= 0) & (ys >= 0) & (xs < w) & (ys < h)
    out = np.full(len(points), np.nan)
    scored = np.zeros(len(points), bool)
    for i in np.nonzero(inside)[0]:
        if known[ys[i], xs[i]]:
            scored[i] = True
            if status[i]:
                out[i] = np.hypot(*(flow[i] - truth[ys[i], xs[i]]))
    return out, scored


def mean_or_none(values):
    values = values[np.isfinite(values)]
    return float(values.mean()) if len(values) else None


def run_opencv(args, f0, f1, points):
    """OpenCV's tracks of `points` (float32, N x 2) from f0 into f1: flow (N x 2), status (N,
    bool) and the median time of `args.runs` calls, ms."""
    a = cv2.imread(f0, cv2.IMREAD_GRAYSCALE)
    b = cv2.imread(f1, cv2.IMREAD_GRAYSCALE)
    if a is None or b is None:
        print(f"compare_flow_opencv.py: cannot read {f0} or {f1}", file=sys.stderr)
        sys.exit(2)
    if a.shape != b.shape:
        print(f"compare_flow_opencv.py: {f0} is {a.shape[1]} x {a.shape[0]} but {f1} is "
              f"{b.shape[1]} x {b.shape[0]}", file=sys.stderr)
        sys.exit(2)
    if len(points) == 0:
        return np.zeros((0, 2)), np.zeros(0, bool), 0.0
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, args.iterations, 0.01)
    times = []
    for _ in range(args.runs):
        start = time.perf_counter()
        nxt, status, _err = cv2.calcOpticalFlowPyrLK(
            a, b, points.reshape(-1, 1, 2), None, winSize=(args.window, args.window),
            maxLevel=args.levels - 1, criteria=criteria)
        times.append((time.perf_counter() - start) * 1e3)
    cv_flow = nxt.reshape(-1, 2).astype(np.float64) - points
    cv_status = status.reshape(-1).astype(bool)
    return cv_flow, cv_status, statistics.median(times)


def read_points(path):
    """The x, y columns of a CSV, as float32 N x 2."""
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            if not reader.fieldnames or "x" not in reader.fieldnames \
                    or "y" not in reader.fieldnames:
                raise ValueError("the header must have x and y columns")
            pts = [[float(r["x"]), float(r["y"])] for r in reader]
    except (OSError, ValueError, TypeError) as e:
        print(f"compare_flow_opencv.py: --points {path}: {e}", file=sys.stderr)
        sys.exit(2)
    points = np.array(pts, np.float32).reshape(-1, 2)
    if not np.isfinite(points).all():
        print(f"compare_flow_opencv.py: --points {path}: a point is not finite", file=sys.stderr)
        sys.exit(2)
    return points


def opencv_on_points(args):
    """--points mode: OpenCV alone on the given points; one JSON object."""
    f0, f1, gt = args.pair
    points = read_points(args.points)
    cv_flow, cv_status, cv_ms = run_opencv(args, f0, f1, points)
    try:
        truth, known = read_flo(gt)
    except (OSError, ValueError) as e:
        print(f"compare_flow_opencv.py: {gt}: {e}", file=sys.stderr)
        sys.exit(2)
    cv_epe, scored = epe(points, cv_flow, cv_status, truth, known)
    n_scored = int(scored.sum())
    finite = cv_epe[scored][np.isfinite(cv_epe[scored])]
    if args.out:
        with open(args.out, "w", newline="") as f:
            f.write("x,y,u,v,status\n")
            for (x, y), (u, v), s in zip(points, cv_flow, cv_status):
                u, v = (float(u), float(v)) if s else (0.0, 0.0)
                f.write(f"{float(x)},{float(y)},{u},{v},{int(s)}\n")
    return {
        "points": int(len(points)),
        "opencv_ms": cv_ms,
        "opencv_runs": args.runs,
        "opencv_tracked": int(cv_status.sum()),
        "scored_points": n_scored,
        "opencv_epe_mean_px": float(finite.mean()) if len(finite) else None,
        "opencv_epe_median_px": float(np.median(finite)) if len(finite) else None,
        "opencv_tracked_fraction": float(len(finite) / n_scored) if n_scored else None,
        "opencv_version": cv2.__version__,
        "window": args.window, "levels": args.levels, "iterations": args.iterations,
    }


def compare(args, name, f0, f1, gt):
    with tempfile.TemporaryDirectory() as tmp:
        csv_path = os.path.join(tmp, "tracks.csv")
        cmd = [args.pinpoint, "eval", "flow", f0, f1, gt, "--grid", str(args.grid),
               "--window", str(args.window), "--levels", str(args.levels),
               "--iterations", str(args.iterations), "--out", csv_path,
               "--repeat", str(args.runs), "--window-sigma", str(args.window_sigma)]
        cmd += ["--base-sigma", str(args.base_sigma)]
        if args.affine is not None:
            cmd += ["--affine", args.affine]
        cmd += ["--json"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            print(f"compare_flow_opencv.py: {' '.join(cmd)} failed: {done.stderr.strip()}",
                  file=sys.stderr)
            sys.exit(2)
        ours_json = json.loads(done.stdout)
        with open(csv_path) as f:
            rows = list(csv.DictReader(f))
        fb_json = None
        if args.fb_px > 0:
            # The same settings, without writing the tracks again.
            out_at = cmd.index("--out")
            fb_cmd = cmd[:out_at] + cmd[out_at + 2:] + ["--fb-px", str(args.fb_px)]
            fb_done = subprocess.run(fb_cmd, capture_output=True, text=True)
            if fb_done.returncode != 0:
                print(f"compare_flow_opencv.py: {' '.join(fb_cmd)} failed: "
                      f"{fb_done.stderr.strip()}", file=sys.stderr)
                sys.exit(2)
            fb_json = json.loads(fb_done.stdout)
    points = np.array([[float(r["x"]), float(r["y"])] for r in rows], np.float32)
    ours_flow = np.array([[float(r["u"]), float(r["v"])] for r in rows])
    ours_status = np.array([r["status"] == "1" for r in rows])

    cv_flow, cv_status, cv_ms = run_opencv(args, f0, f1, points)

    truth, known = read_flo(gt)
    ours_epe, scored = epe(points, ours_flow, ours_status, truth, known)
    cv_epe, _ = epe(points, cv_flow, cv_status, truth, known)
    both = np.isfinite(ours_epe) & np.isfinite(cv_epe)
    n_scored = int(scored.sum())
    ours_ms = ours_json["ms"]
    return {
        "sequence": name,
        "points": n_scored,
        "pinpoint_epe_mean_px": mean_or_none(ours_epe[scored]),
        "opencv_epe_mean_px": mean_or_none(cv_epe[scored]),
        "pinpoint_tracked_fraction": float(np.isfinite(ours_epe[scored]).mean()) if n_scored else None,
        "opencv_tracked_fraction": float(np.isfinite(cv_epe[scored]).mean()) if n_scored else None,
        "common_points": int(both.sum()),
        "common_pinpoint_epe_mean_px": mean_or_none(ours_epe[both]),
        "common_opencv_epe_mean_px": mean_or_none(cv_epe[both]),
        "pinpoint_ms": ours_ms,
        "opencv_ms": cv_ms,
        "speed_ratio": cv_ms / ours_ms if ours_ms > 0 else None,
        "pinpoint_reported_epe_mean_px": ours_json["epe_mean_px"],
        "fb_px": args.fb_px if fb_json else None,
        "pinpoint_fb_epe_mean_px": fb_json["epe_mean_px"] if fb_json else None,
        "pinpoint_fb_tracked_fraction": fb_json["tracked_fraction"] if fb_json else None,
        "pinpoint_fb_ms": fb_json["ms"] if fb_json else None,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pinpoint", help="the pinpoint binary (release); required unless "
                        "--points")
    parser.add_argument("--data", default=DEFAULT_DATA, help="the Middlebury folder")
    parser.add_argument("--pair", nargs=3, metavar=("F0", "F1", "GT"),
                        help="compare on this pair only")
    parser.add_argument("--grid", type=int, default=16)
    parser.add_argument("--window", type=int, default=21)
    parser.add_argument("--levels", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--runs", type=int, default=11, help="timed runs of each, median")
    parser.add_argument("--window-sigma", type=float, default=0.4,
                        help="our window weights' sigma as a fraction of the window "
                             "(0: equal weights, as OpenCV)")
    parser.add_argument("--base-sigma", type=float, default=0.0,
                        help="our pyramid's finest-level blur, pixels (default 0: none, "
                             "pinpoint's default; 0.8 is for the noisy descent camera)")
    parser.add_argument("--affine", choices=["true", "false"], default=None,
                        help="our affine window fit at the finest level (false: translation "
                             "alone, as OpenCV; default: pinpoint's)")
    parser.add_argument("--fb-px", type=float, default=1.0,
                        help="also run ours with this forward-backward check (0: do not)")
    parser.add_argument("--points", help="CSV with x,y columns: run OpenCV alone on these "
                        "points (needs --pair)")
    parser.add_argument("--out", help="with --points: write OpenCV's tracks here "
                        "(x,y,u,v,status)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    if args.runs < 1 or args.window < 2 or args.levels < 1 or args.iterations < 1:
        parser.error("--runs, --levels and --iterations must be at least 1, --window 2")
    if args.points:
        if not args.pair:
            parser.error("--points needs --pair F0 F1 GT")
        print(json.dumps(opencv_on_points(args)))
        return
    if args.out:
        parser.error("--out goes with --points")
    if not args.pinpoint:
        parser.error("--pinpoint is required (unless --points)")

    if args.pair:
        pairs = [(os.path.basename(args.pair[0]), *args.pair)]
    else:
        if not os.path.isdir(args.data):
            print(f"compare_flow_opencv.py: --data {args.data} is not a folder", file=sys.stderr)
            sys.exit(2)
        pairs = []
        for name in sorted(os.listdir(args.data)):
            d = os.path.join(args.data, name)
            if os.path.exists(os.path.join(d, "flow10.flo")):
                pairs.append((name, os.path.join(d, "frame10.png"),
                              os.path.join(d, "frame11.png"), os.path.join(d, "flow10.flo")))
            elif os.path.exists(os.path.join(d, "correct_yos.flo")):
                pairs.append((name, os.path.join(d, "yos9.png"), os.path.join(d, "yos10.png"),
                              os.path.join(d, "correct_yos.flo")))
    results = []
    for name, f0, f1, gt in pairs:
        r = compare(args, name, f0, f1, gt)
        results.append(r)
        print(json.dumps(r))
    ok = [r for r in results if r["pinpoint_epe_mean_px"] is not None
          and r["opencv_epe_mean_px"] is not None]
    print(json.dumps({
        "summary": True,
        "sequences": len(results),
        "pinpoint_not_worse_on": sum(r["pinpoint_epe_mean_px"] <= r["opencv_epe_mean_px"]
                                     for r in ok),
        "common_pinpoint_not_worse_on": sum(
            r["common_pinpoint_epe_mean_px"] <= r["common_opencv_epe_mean_px"] for r in ok),
        "pinpoint_fb_not_worse_on": sum(
            r["pinpoint_fb_epe_mean_px"] is not None
            and r["pinpoint_fb_epe_mean_px"] <= r["opencv_epe_mean_px"] for r in ok),
        "median_speed_ratio": statistics.median(r["speed_ratio"] for r in results)
        if results else None,
        "window": args.window, "levels": args.levels, "grid": args.grid,
        "window_sigma": args.window_sigma,
        "base_sigma": args.base_sigma, "affine": args.affine,
    }))


if __name__ == "__main__":
    main()
