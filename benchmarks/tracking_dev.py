"""Tracker development on TRAINING seeds: ATE of config variants and the accuracy of every pose-graph edge.

``benchmarks/tracking.py`` measures the held-out sequences and refuses training seeds;
choices of tracker settings are made here instead, on synthetic training seeds (< 1_000_000),
so that the held-out figures stay unbiased.

    python benchmarks/tracking_dev.py --seeds 20 21 22 23 24 25 26 27
    python benchmarks/tracking_dev.py --seeds 23 --edges            # per-edge errors against ground truth
    python benchmarks/tracking_dev.py --seeds 20 --variant fb-off edge_max_fb_error_m=0 edge_max_fb_error_deg=0
    python benchmarks/tracking_dev.py --seeds 20 21 --spec-extra noise=1,real_sensor=1,speed=2   # with real-sensor effects

Prints, per seed and variant, ATE RMSE (cm, rigid alignment), keyframe / loop counts and
the tracker's mean time per frame (everything ``track`` does, loop closure included);
with ``--edges``, the error of each odometry and candidate edge's relative pose against
ground truth (cm, degrees) and the worst ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import yaml  # noqa: E402

import tracking as bench  # noqa: E402
from gs4.slam.tracking import TrackerConfig, make_tracker, pose_change  # noqa: E402


def edge_errors(tracker, frames: list) -> list[tuple[str, int, int, float, float]]:
    """(kind, source frame, target frame, error cm, error deg) of every pose-graph edge against ground truth."""
    gt = {f.index: f.T_world_camera for f in frames}
    out = []
    keyframes = tracker.graph.keyframes
    for e in tracker.graph.edges:
        a, b = keyframes[e.source].frame_index, keyframes[e.target].frame_index
        dt, dr = pose_change(np.linalg.inv(gt[b]) @ gt[a], e.T_target_source)
        out.append(("candidate" if e.uncertain else "odometry", a, b, 100.0 * dt, dr))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--variant", nargs="+", action="append", default=[], metavar=("NAME", "KEY=VALUE"),
                    help="a named variant with tracker overrides (repeatable); 'default' runs too unless --skip-default")
    ap.add_argument("--edges", action="store_true", help="print the accuracy of the pose-graph edges")
    ap.add_argument("--skip-default", action="store_true", help="run only the named variants")
    ap.add_argument("--spec-extra", default="", metavar="KEY=VALUE,...",
                    help="more synthetic-scene options, e.g. noise=1,real_sensor=1,speed=2 (the real-sensor effects, faster motion)")
    args = ap.parse_args()
    for s in args.seeds:
        if s >= 1_000_000:
            ap.error(f"--seeds: {s} is a held-out seed; develop on training seeds < 1000000 (benchmarks/tracking.py measures held-out ones)")
    torch.set_num_threads(2)
    variants = {"default": {}}
    for name, *items in args.variant:
        over = {}
        for item in items:
            key, sep, value = item.partition("=")
            if not sep or not hasattr(TrackerConfig, key):
                ap.error(f"--variant {name}: expected KEY=VALUE with a TrackerConfig key, got {item!r}")
            over[key] = yaml.safe_load(value)
        variants[name] = over
    if args.skip_default and len(variants) > 1:
        del variants["default"]
    base = TrackerConfig(method="hybrid")
    results: dict[str, list[float]] = {v: [] for v in variants}
    times: dict[str, list[float]] = {v: [] for v in variants}
    for seed in args.seeds:
        frames = bench.load_frames(f"synthetic:seed={seed},frames={args.frames}" + (f",{args.spec_extra}" if args.spec_extra else ""), args.width, args.height, args.frames)
        for name, over in variants.items():
            tracker = make_tracker(dataclasses.replace(base, **over))
            ms = []
            for f in frames:
                ms.append(1000.0 * tracker.track(f).timings.get("total", 0.0))
            tracker.finish()
            ate = bench.ate_cm(tracker.trajectory(), frames)
            results[name].append(ate)
            times[name].append(float(np.mean(ms)))
            print(f"seed {seed} {name}: ATE {ate:.3f} cm, {len(tracker.keyframe_indices)} keyframes, {len(tracker.graph.loop_closures)} loop closures, "
                  f"{np.mean(ms):.1f} ms/frame (load {os.getloadavg()[0]:.1f})", flush=True)
            if args.edges:
                errs = edge_errors(tracker, frames)
                for kind in ("odometry", "candidate"):
                    e = np.array([x[3] for x in errs if x[0] == kind])
                    if e.size:
                        print(f"  {kind} edges: {e.size}, error cm median {np.median(e):.2f} max {e.max():.2f}, > 2 cm: {(e > 2).sum()}")
                for kind, a, b, dt, dr in sorted(errs, key=lambda x: -x[3])[:8]:
                    print(f"    {kind} {a} -> {b}: {dt:.2f} cm {dr:.2f} deg")
    for name, v in results.items():
        print(f"{name}: mean ATE {np.mean(v):.3f} cm, median {np.median(v):.3f}, {np.mean(times[name]):.1f} ms/frame over seeds {args.seeds}: "
              f"{[round(x, 3) for x in v]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
