#!/usr/bin/env python3
"""Compares our Horn slope (`pinpoint slope`) with `gdaldem slope` on the same DEM band.

    scripts/gdal-bin.sh                                  # gdaldem (once)
    target/release/pinpoint slope --dem DEM.tif --band N --out ours.tif
    python3 scripts/compare_slope_gdaldem.py --dem DEM.tif --band N --ours ours.tif
    python3 scripts/compare_slope_gdaldem.py --dem DEM.tif --band N \\
        --pinpoint target/release/pinpoint             # runs and times ours too

`--band` counts from 0, as `pinpoint slope --band` does (gdaldem's -b counts from 1; the
script adds 1). gdaldem runs with its defaults (Horn, scale 1, degrees, no -compute_edges),
`--runs` times; the median wall time of the process is `gdaldem_ms` (start-up, reading the DEM
and writing the slope file included). When GDAL's Python bindings (Debian's python3-gdal,
which gdal-bin pulls in) are importable, `gdaldem_compute_ms` is the median time of
`gdal.DEMProcessing` from an in-memory band to an in-memory result: the computation alone,
which is what `pinpoint slope --json` reports as `ms`. `gdal_translate_ms` (copying the band to
a float32 GeoTIFF) is a yardstick for the start-up and file IO inside `gdaldem_ms`.

With `--pinpoint BIN`, the script also runs `BIN slope --json` `--runs` times on the same band:
`pinpoint_ms` is the median process wall time (comparable with `gdaldem_ms`) and
`pinpoint_compute_ms` the median of its `ms` (comparable with `gdaldem_compute_ms`); its output
is the slope compared unless `--ours` is given.

Both rasters are read with `gdal_translate -of ENVI` (raw float32, any input layout) and the
standard library, so numpy is not needed. Cells are compared where both are known: finite and
not their file's nodata value. `nodata_mismatch_cells` counts cells known in one and not the
other.

Where the difference comes from. GDAL (3.6 and later) adds up Horn's weighted sums in float32
(its window is `float`; only the division is in double), while ours are in float64. On a DEM
far from 0 m (the lunar ones sit near -1400 m) that rounding alone moves gdaldem's slope by up
to a few thousandths of a degree. When numpy is importable the script therefore also computes,
from the same DEM band, an independent float64 Horn (`f64_ours_max_abs_diff_deg`,
`f64_gdaldem_max_abs_diff_deg`: each slope against it) and an emulation of GDAL's float32 sums
(`f32_sums_gdaldem_max_abs_diff_deg`: 0 when gdaldem is exactly that). `f32_sums_bound_deg` is
an upper bound on the float32 summation error of the slope (from the largest |elevation|).

Prints one JSON line; on bad input prints a message and exits with status 2.
"""

import argparse
import array
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time


def die(message):
    print(f"compare_slope_gdaldem.py: {message}", file=sys.stderr)
    sys.exit(2)


def run(cmd):
    """Runs a command; returns its stdout, or exits naming the command and its stderr."""
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    except OSError as e:
        die(f"cannot run {cmd[0]}: {e}")
    if done.returncode != 0:
        die(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr.strip()}")
    return done.stdout


def timed_runs(cmd, runs):
    """Median wall time of `runs` runs of a command, in ms, and the last run's stdout."""
    times, stdout = [], ""
    for _ in range(runs):
        t0 = time.perf_counter()
        stdout = run(cmd)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), stdout


def band_info(path, band):
    """(bands, rows, cols, nodata or None) of 0-based band `band` of a raster."""
    info = json.loads(run(["gdalinfo", "-json", path]))
    bands = info.get("bands", [])
    if not 0 <= band < len(bands):
        die(f"{path} has {len(bands)} band(s); --band {band} is out of range (counting from 0)")
    cols, rows = info["size"]
    nodata = bands[band].get("noDataValue")
    return len(bands), rows, cols, None if nodata is None else float(nodata)


def read_band(path, band, work):
    """0-based band `band` of a raster as (rows, cols, array('f') of known-or-None values)."""
    _, rows, cols, nodata = band_info(path, band)
    raw = os.path.join(work, f"read_{len(os.listdir(work))}.bin")
    run(["gdal_translate", "-q", "-of", "ENVI", "-ot", "Float32", "-b", str(band + 1), path, raw])
    byte_order = 0
    with open(os.path.splitext(raw)[0] + ".hdr", encoding="ascii", errors="replace") as f:
        for line in f:
            key, _, value = line.partition("=")
            if key.strip().lower() == "byte order":
                byte_order = int(value.strip())
    values = array.array("f")
    with open(raw, "rb") as f:
        values.frombytes(f.read())
    if (byte_order == 1) != (sys.byteorder == "big"):
        values.byteswap()
    if len(values) != rows * cols:
        die(f"{path}: read {len(values)} values, the {rows} x {cols} grid needs {rows * cols}")
    return rows, cols, values, nodata


try:
    import numpy as np
except ImportError:
    np = None


def known(v, nodata):
    return v == v and abs(v) != float("inf") and (nodata is None or v != nodata)


def compare(a, a_nodata, b, b_nodata):
    """Agreement of two slope rasters (flat float32 arrays) where both are known."""
    if np is not None:
        x, y = as_nan(a, a_nodata), as_nan(b, b_nodata)
        kx, ky = np.isfinite(x), np.isfinite(y)
        both = kx & ky
        d = np.abs(x[both].astype(np.float64) - y[both])
        count = int(both.sum())
        worst = float(d.max()) if count else 0.0
        total = float(d.sum())
        mismatch = int((kx != ky).sum())
    else:
        count, total, worst, mismatch = 0, 0.0, 0.0, 0
        for x, y in zip(a, b):
            kx, ky = known(x, a_nodata), known(y, b_nodata)
            if kx and ky:
                d = abs(x - y)
                count += 1
                total += d
                worst = max(worst, d)
            elif kx != ky:
                mismatch += 1
    return {
        "compared_cells": count,
        "max_abs_diff_deg": worst if count else None,
        "mean_abs_diff_deg": total / count if count else None,
        "nodata_mismatch_cells": mismatch,
    }


def as_nan(values, nodata):
    """A float32 numpy copy with nodata and non-finite values as NaN."""
    x = np.frombuffer(values, dtype=np.float32).astype(np.float32)
    bad = ~np.isfinite(x)
    if nodata is not None and nodata == nodata:
        bad |= x == np.float32(nodata)
    x[bad] = np.nan
    return x


def horn_references(dem, rows, cols, ew_res, ns_res):
    """(float64 Horn slope, GDAL-style float32-sums Horn slope), both rows x cols, degrees,
    NaN on the border and where a window cell is unknown."""
    z32 = dem.reshape(rows, cols)
    out = []
    for dtype in (np.float64, np.float32):
        z = z32.astype(dtype)
        a, b, c = z[:-2, :-2], z[:-2, 1:-1], z[:-2, 2:]
        d, f = z[1:-1, :-2], z[1:-1, 2:]
        g, h, i = z[2:, :-2], z[2:, 1:-1], z[2:, 2:]
        # GDAL's order of operations: ((a + d) + d) + g etc., in the DEM's type.
        sx = ((((a + d) + d) + g) - (((c + f) + f) + i)).astype(np.float64) / ew_res
        sy = ((((g + h) + h) + i) - (((a + b) + b) + c)).astype(np.float64) / ns_res
        s = np.full((rows, cols), np.nan, dtype=np.float32)
        s[1:-1, 1:-1] = np.degrees(np.arctan(np.sqrt(sx * sx + sy * sy) / 8.0))
        m = np.isfinite(z32)
        known9 = np.ones((rows - 2, cols - 2), dtype=bool)
        for dr in range(3):
            for dc in range(3):
                known9 &= m[dr : rows - 2 + dr, dc : cols - 2 + dc]
        s[1:-1, 1:-1][~known9] = np.nan
        out.append(s.ravel())
    return out


def max_diff(a, b):
    both = np.isfinite(a) & np.isfinite(b)
    return float(np.abs(a[both].astype(np.float64) - b[both]).max()) if both.any() else None


def gdal_compute_ms(dem, band, runs):
    """Median ms of GDAL's slope from memory to memory, or None without the Python bindings."""
    try:
        from osgeo import gdal  # noqa: PLC0415
    except ImportError:
        return None, None
    gdal.UseExceptions()
    src = gdal.Translate("", dem, format="MEM", bandList=[band + 1])
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        out = gdal.DEMProcessing("", src, "slope", format="MEM")
        out.FlushCache()
        times.append((time.perf_counter() - t0) * 1e3)
        out = None
    return statistics.median(times), gdal.__version__


def reference_figures(dem_path, band, work, g, g_nodata, o, o_nodata):
    """Ours and gdaldem's slope against a float64 Horn and a float32-sums Horn of the DEM."""
    info = json.loads(run(["gdalinfo", "-json", dem_path]))
    transform = info.get("geoTransform")
    if not transform or transform[2] != 0 or transform[4] != 0:
        return {"note_reference": "the DEM is not north-up: no float64 reference"}
    rows, cols, dem, nodata = read_band(dem_path, band, work)
    z = as_nan(dem, nodata)
    ref64, ref32 = horn_references(z, rows, cols, transform[1], transform[5])
    gd, ours = as_nan(g, g_nodata), as_nan(o, o_nodata)
    # |error of a float32 sum of 4 terms| <= 3 ulp(4M)/2, two of them and the difference
    # <= 4 ulp(4M); each gradient component then errs by at most that / (8 res), the
    # gradient's length by sqrt(2) times it, and the angle by no more (d atan/dg <= 1).
    big = float(np.nanmax(np.abs(z))) if np.isfinite(z).any() else 0.0
    ulp = float(np.spacing(np.float32(4.0 * big)))
    res = min(abs(transform[1]), abs(transform[5]))
    bound = float(np.degrees(np.sqrt(2.0) * 4.0 * ulp / (8.0 * res)))
    return {
        "f64_ours_max_abs_diff_deg": max_diff(ours, ref64),
        "f64_gdaldem_max_abs_diff_deg": max_diff(gd, ref64),
        "f32_sums_gdaldem_max_abs_diff_deg": max_diff(gd, ref32),
        "f32_sums_bound_deg": bound,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dem", required=True, help="the DEM GeoTIFF")
    p.add_argument("--band", type=int, default=0, help="its elevation band, counting from 0")
    p.add_argument("--ours", help="our slope GeoTIFF (band 0) to compare")
    p.add_argument("--pinpoint", help="run and time this pinpoint binary's `slope` too")
    p.add_argument("--runs", type=int, default=5, help="timed runs of each (median reported)")
    p.add_argument("--work-dir", help="where to put temporary files (default: a new temp dir)")
    args = p.parse_args()
    if args.runs < 1:
        die("--runs must be at least 1")
    if not os.path.isfile(args.dem):
        die(f"--dem {args.dem}: no such file")
    if args.ours is not None and not os.path.isfile(args.ours):
        die(f"--ours {args.ours}: no such file")
    for tool in ("gdaldem", "gdalinfo", "gdal_translate"):
        if shutil.which(tool) is None:
            die(f"{tool} not found on PATH: run scripts/gdal-bin.sh")
    bands, rows, cols, _ = band_info(args.dem, args.band)

    work = tempfile.mkdtemp(prefix="slope-gdaldem-", dir=args.work_dir)
    try:
        gdal_out = os.path.join(work, "gdaldem_slope.tif")
        gdaldem_ms, _ = timed_runs(
            ["gdaldem", "slope", "-q", "-b", str(args.band + 1), args.dem, gdal_out], args.runs
        )
        copy = os.path.join(work, "copy.tif")
        translate_ms, _ = timed_runs(
            ["gdal_translate", "-q", "-ot", "Float32", "-b", str(args.band + 1), args.dem, copy],
            args.runs,
        )
        compute_ms, bindings = gdal_compute_ms(args.dem, args.band, args.runs)
        version = run(["gdalinfo", "--version"]).strip()

        out = {
            "dem": args.dem,
            "band": args.band,
            "bands": bands,
            "rows": rows,
            "cols": cols,
            "runs": args.runs,
            "gdal_version": version,
            "gdaldem_ms": gdaldem_ms,
            "gdaldem_compute_ms": compute_ms,
            "gdal_translate_ms": translate_ms,
        }
        ours = args.ours
        if args.pinpoint:
            pin_out = os.path.join(work, "pinpoint_slope.tif")
            cmd = [args.pinpoint, "slope", "--dem", args.dem, "--band", str(args.band),
                   "--out", pin_out, "--json"]
            times, computes = [], []
            for _ in range(args.runs):
                t0 = time.perf_counter()
                report = json.loads(run(cmd))
                times.append((time.perf_counter() - t0) * 1e3)
                computes.append(report["ms"])
            out["pinpoint_ms"] = statistics.median(times)
            out["pinpoint_compute_ms"] = statistics.median(computes)
            out["process_ratio_gdaldem_over_pinpoint"] = out["gdaldem_ms"] / out["pinpoint_ms"]
            if compute_ms is not None and out["pinpoint_compute_ms"] > 0:
                out["compute_ratio_gdaldem_over_pinpoint"] = (
                    compute_ms / out["pinpoint_compute_ms"]
                )
            if ours is None:
                ours = pin_out
        if ours is not None:
            g_rows, g_cols, g, g_nodata = read_band(gdal_out, 0, work)
            o_rows, o_cols, o, o_nodata = read_band(ours, 0, work)
            if (g_rows, g_cols) != (o_rows, o_cols):
                die(f"gdaldem wrote {g_rows} x {g_cols}, {ours} is {o_rows} x {o_cols}")
            out.update(compare(g, g_nodata, o, o_nodata))
            if np is not None:
                out.update(reference_figures(args.dem, args.band, work, g, g_nodata, o, o_nodata))
        if bindings is None:
            out["note"] = "no GDAL Python bindings: gdaldem_compute_ms unavailable"
        print(json.dumps(out))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
