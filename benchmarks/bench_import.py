"""Import speed against the issue's targets (measured in one run, printed as a table).

1. One hour of 250 Hz eye + 200 Hz head (Neon-style gaze.csv + imu.csv), read,
   aligned and segmented with ``read_recordings``: target <= 10 s.
2. A ~100 MB BVH (CMU-sized skeleton, 96 channels) read with ``read_bvh``
   (parse + forward kinematics of the pelvis-chest-head chain): target <= 10 s.
3. The column-map path (``read_recordings(..., columns=MAP)``: read, align, segment)
   on a ~1 GB CSV (8 columns, 4 of them mapped) and a ~1 GB MATLAB v7.3 .mat
   (HDF5, continuous vectors), each in a child process whose peak resident memory
   above its own baseline (Python + imports) is compared with 3x the bytes read.

The files are generated in a temporary folder first (not timed; ``--tmp`` picks
the folder, deleted afterwards). Run:
``python benchmarks/bench_import.py [--minutes M] [--bvh-mb N] [--columns-mb N]``
(``--columns-mb 0`` skips case 3).
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from gazeshare.importers import (
    align_streams,
    read_bvh,
    read_neon,
    read_recordings,
    segment_gaze_shifts,
)
from gazeshare.model import share_angles


def write_neon(folder: Path, minutes: float, seed=0):
    rng = np.random.default_rng(seed)
    seconds = minutes * 60

    def shifts(t):
        # a gaze shift every ~1.5 s: eye + head split by the share model, smooth ramps
        n = int(seconds / 1.5)
        onset = np.arange(n) * 1.5 + 0.5
        yaw = rng.choice([-1, 1], n) * rng.uniform(5, 60, n)
        pitch = rng.uniform(-15, 15, n)
        s = share_angles(yaw, pitch)
        return (
            onset,
            yaw,
            pitch,
            s.head_yaw_deg + s.torso_yaw_deg + s.root_yaw_deg,
            s.head_pitch_deg,
        )

    onset, yaw, pitch, hyaw, hpitch = shifts(None)
    cum = lambda v: np.r_[0.0, np.cumsum(v)]  # noqa: E731

    def pose(t, lag, dur, amp):
        k = np.searchsorted(onset, t) - 1
        x = np.clip((t - onset[np.clip(k, 0, None)] - lag) / dur, 0, 1)
        base = cum(amp)[np.clip(k, 0, None)]
        step = np.where(k >= 0, amp[np.clip(k, 0, None)] * x * x * (3 - 2 * x), 0.0)
        return np.where(k >= 0, base + step, 0.0)

    te = np.arange(0, seconds, 1 / 250)
    th = np.arange(0, seconds, 1 / 200) + 0.003
    gy, gp = pose(te, 0, 0.08, yaw), pose(te, 0, 0.08, pitch)
    ey = gy - pose(te, 0.03, 0.4, hyaw) + 0.1 * rng.standard_normal(len(te))
    ep = gp - pose(te, 0.03, 0.4, hpitch) + 0.1 * rng.standard_normal(len(te))
    t0 = 1_700_000_000_000_000_000
    pd.DataFrame(
        {
            "section id": "s",
            "recording id": "r",
            "timestamp [ns]": t0 + (te * 1e9).astype(np.int64),
            "gaze x [px]": 800.0,
            "gaze y [px]": 600.0,
            "worn": 1,
            "fixation id": "",
            "blink id": "",
            "azimuth [deg]": np.round(-ey, 4),
            "elevation [deg]": np.round(ep, 4),
        }
    ).to_csv(folder / "gaze.csv", index=False)
    hy = pose(th, 0.03, 0.4, hyaw)
    pd.DataFrame(
        {
            "section id": "s",
            "recording id": "r",
            "timestamp [ns]": t0 + (th * 1e9).astype(np.int64),
            "gyro x [deg/s]": 0.0,
            "gyro y [deg/s]": 0.0,
            "gyro z [deg/s]": 0.0,
            "acceleration x [g]": 0.0,
            "acceleration y [g]": -1.0,
            "acceleration z [g]": 0.0,
            "roll [deg]": 0.0,
            "pitch [deg]": np.round(pose(th, 0.03, 0.4, hpitch), 4),
            "yaw [deg]": np.round((hy + 180) % 360 - 180, 4),
            "quaternion w": "",
            "quaternion x": "",
            "quaternion y": "",
            "quaternion z": "",
        }
    ).to_csv(folder / "imu.csv", index=False)
    return len(te), len(th)


def write_bvh(path: Path, megabytes: float, seed=0):
    """A CMU-sized skeleton (31 joints, 96 channels, mixed orders); frames tiled from a block."""
    from gazeshare.model import BvhJoint, BvhSkeleton, motion_header

    chain = ["Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head"]
    orders = [("Zrotation", "Yrotation", "Xrotation"), ("Zrotation", "Xrotation", "Yrotation"),
              ("Xrotation", "Yrotation", "Zrotation")]
    joints = [BvhJoint("Hips", (0, 0, 0), None, ("Xposition", "Yposition", "Zposition")
                       + orders[0])]
    joints += [BvhJoint(name, (0, 2, 0), chain[k - 1], orders[k % 3])
               for k, name in enumerate(chain[1:], 1)]
    # arms and legs hang off the hips: 24 more joints, named by side
    joints += [BvhJoint(f"{side}{limb}{seg}", (sx * 2, oy, 0), "Hips", orders[0],
                        end_site=(1, 0, 0))
               for side, sx in (("Left", 1), ("Right", -1))
               for limb, oy in (("UpLeg", -1), ("Arm", 0)) for seg in range(6)]
    skeleton = BvhSkeleton(joints)
    rng = np.random.default_rng(seed)
    block = rng.uniform(-40, 40, (1000, skeleton.n_channels))
    buf = io.StringIO()
    np.savetxt(buf, block, fmt="%.5f")
    text = buf.getvalue()
    reps = max(1, int(round(megabytes * 1e6 / len(text))))
    with open(path, "w") as fh:
        fh.write(motion_header(skeleton, 1000 * reps, 0.008333))
        for _ in range(reps):
            fh.write(text)
    return 1000 * reps, skeleton.n_channels


def _gaze_session(n, rate=250.0, seed=0):
    """``n`` samples of eye + head-in-world yaw/pitch with a gaze shift every 1.5 s."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    k = (t // 1.5).astype(np.int64)
    n_s = int(k[-1]) + 1
    pos = rng.uniform(-40, 40, n_s + 1)  # gaze positions: each shift goes to the next one
    pos[0] = 0.0
    amp = np.diff(pos)
    posp = np.r_[0.0, rng.uniform(-10, 10, n_s)]
    pit = np.diff(posp)
    base, basep = pos[:-1], posp[:-1]
    x = np.clip((t - k * 1.5 - 0.5) / 0.08, 0, 1)
    xh = np.clip((t - k * 1.5 - 0.53) / 0.4, 0, 1)
    s, sh = x * x * (3 - 2 * x), xh * xh * (3 - 2 * xh)
    gy = base[k] + amp[k] * s
    hy = 0.6 * (base[k] + amp[k] * sh)
    gp = basep[k] + pit[k] * s
    hp = 0.5 * (basep[k] + pit[k] * sh)
    noise = 0.05 * rng.standard_normal((2, n))
    return t, gy - hy + noise[0], gp - hp + noise[1], hy, hp


def write_columns_csv(path: Path, megabytes: float):
    """A lab CSV: time, 4 mapped angle columns and 3 that the map does not name."""
    bytes_per_row = 79
    n = int(megabytes * 1e6 / bytes_per_row)
    step = 2_000_000
    with open(path, "w") as fh:
        fh.write("time_s,eye_h,eye_v,head_h,head_v,pupil_mm,confidence,marker\n")
        for a in range(0, n, step):
            t, ey, ep, hy, hp = _gaze_session(min(step, n - a), seed=a)
            t = t + a / 250.0
            df = pd.DataFrame({"t": t, "ey": ey, "ep": ep, "hy": hy, "hp": hp,
                               "pupil": 3.5, "conf": 0.97, "marker": 0})
            df.to_csv(fh, header=False, index=False, float_format="%.6f")
    return n


def write_columns_mat73(path: Path, megabytes: float):
    """A v7.3 .mat (HDF5 after a 512-byte MATLAB header) with a struct of 5 vectors."""
    import h5py

    n = int(megabytes * 1e6 / (5 * 8))
    t, ey, ep, hy, hp = _gaze_session(n, seed=1)
    with h5py.File(path, "w", userblock_size=512) as f:
        g = f.create_group("rec")
        for name, v in (("t", t), ("eye_h", ey), ("eye_v", ep), ("head_h", hy),
                        ("head_v", hp)):
            g.create_dataset(name, data=v[None, :])  # MATLAB's 1 x n
            del v
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, HDF5 schema 1.00 .".ljust(116)
                 + b"\x00" * 8 + b"\x00\x02IM")
    return n


_MAPS = {
    "csv": {"format": "gazeshare.columns", "time_s": "time_s", "eye_yaw_deg": "eye_h",
            "eye_pitch_deg": "eye_v", "head_yaw_deg": "head_h", "head_pitch_deg": "head_v"},
    "mat73": {"format": "gazeshare.columns", "time_s": "rec.t", "eye_yaw_deg": "rec.eye_h",
              "eye_pitch_deg": "rec.eye_v", "head_yaw_deg": "rec.head_h",
              "head_pitch_deg": "rec.head_v"},
}


def _child(kind, path, map_path):
    """Run in a fresh process: import, then time read_recordings; peak RSS from the OS."""
    import resource

    from gazeshare.importers import read_recordings as rr

    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    rec, end, _ = rr(path, columns=map_path)
    sec = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"seconds": sec, "baseline_mb": base / 1024, "peak_mb": peak / 1024,
                      "trials": int(len(end)), "rows_out": int(len(rec))}))


def _column_cases(tmp: Path, megabytes: float, rows):
    for kind, writer in (("csv", write_columns_csv), ("mat73", write_columns_mat73)):
        path = tmp / ("big.csv" if kind == "csv" else "big.mat")
        n = writer(path, megabytes)
        map_path = tmp / f"{kind}.json"
        map_path.write_text(json.dumps(_MAPS[kind]))
        size = path.stat().st_size / 1e6
        out = subprocess.run([sys.executable, __file__, "--child", kind, str(path),
                              str(map_path)], capture_output=True, text=True, check=True)
        res = json.loads(out.stdout.strip().splitlines()[-1])
        used = res["peak_mb"] - res["baseline_mb"]
        # bytes read: the CSV file itself; for the .mat, the 5 vectors read (all of it)
        read_mb = size
        rows.append((f"columns {kind} {size:.0f} MB ({n:,} samples, {res['trials']} shifts): "
                     "read+align+segment", res["seconds"], None))
        rows.append((f"  peak memory above baseline {used:.0f} MB = {used / read_mb:.2f} x "
                     f"data read (target < 3 x)", used / read_mb, 3.0))
        path.unlink()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--bvh-mb", type=float, default=100.0)
    ap.add_argument("--columns-mb", type=float, default=1000.0)
    ap.add_argument("--tmp", default=None, help="folder for the generated files")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return _child(*args.child)
    rows = []
    with tempfile.TemporaryDirectory(dir=args.tmp) as tmp:
        tmp = Path(tmp)
        folder = tmp / "neon"
        folder.mkdir()
        n_eye, n_head = write_neon(folder, args.minutes)
        size = sum(p.stat().st_size for p in folder.iterdir()) / 1e6
        t0 = time.perf_counter()
        rec = read_neon(folder)
        t1 = time.perf_counter()
        cont, _ = align_streams(rec)
        t2 = time.perf_counter()
        _, end = segment_gaze_shifts(cont)
        t3 = time.perf_counter()
        t4 = time.perf_counter()
        _, end2, _ = read_recordings([folder])
        t5 = time.perf_counter()
        label = f"{args.minutes:g} min eye 250 Hz + head 200 Hz ({n_eye + n_head:,} rows, {size:.0f} MB)"
        rows.append((label + ": read", t1 - t0, None))
        rows.append(("  align (resample + VOR lag)", t2 - t1, None))
        rows.append((f"  segment ({len(end)} shifts)", t3 - t2, None))
        rows.append(("  read_recordings, all steps", t5 - t4, 10.0 * args.minutes / 60))
        path = tmp / "big.bvh"
        n_frames, n_channels = write_bvh(path, args.bvh_mb)
        mb = path.stat().st_size / 1e6
        t0 = time.perf_counter()
        body = read_bvh(path, skeleton="cmu")
        t1 = time.perf_counter()
        assert len(body.streams[0].time_s) == n_frames
        rows.append(
            (
                f"BVH {mb:.0f} MB ({n_frames:,} frames x {n_channels} channels): read + FK",
                t1 - t0,
                10.0 * mb / 100,
            )
        )
        path.unlink()
        if args.columns_mb > 0:
            _column_cases(tmp, args.columns_mb, rows)
    print(f"{'case':<78} {'seconds':>8} {'target':>7} {'ratio':>6}")
    print("(the 'peak memory' rows give the memory ratio in the seconds column)")
    for label, sec, target in rows:
        tgt = f"{target:.1f}" if target else ""
        ratio = f"{sec / target:.2f}" if target else ""
        print(f"{label:<78} {sec:>8.2f} {tgt:>7} {ratio:>6}")
    print(
        "ratio = measured / target (<= 1 meets it); the machine may be shared: rerun on a quiet one"
    )


if __name__ == "__main__":
    main()
