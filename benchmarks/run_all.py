"""Refresh the results page: every benchmark, one after the other, each with ``--report``.

    python benchmarks/run_all.py --full               # the documented figures -> docs/results.md (hours on 2 cores)
    python benchmarks/run_all.py --quick              # the same scripts at toy sizes -> runs/results_quick.md (minutes)
    python benchmarks/run_all.py --full --only render tracking
    python benchmarks/run_all.py --full --list        # print the commands, run nothing

``--full`` runs the commands whose figures docs/results.md shows, so it replaces those
sections in place. ``--quick`` checks that every script still runs and reports, at sizes
too small to mean anything, into a file of its own (``--results`` to change it), so the
documented figures stay. Timings are only comparable within one run on one machine: run
``--full`` on an otherwise idle machine. A step that fails is named at the end and its
section keeps its previous figures; the exit status is 1 if any step failed.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from report import RESULTS, ROOT

ICL = os.environ.get("GS4_SHARED_DATA", "../shared/data") + "/icl_livingroom1_micro"
TUM = os.environ.get("GS4_SHARED_DATA", "../shared/data") + "/rgbd_dataset_freiburg1_rpy_first120"
SEVEN_SCENES = os.environ.get("GS4_SHARED_DATA", "../shared/data") + "/7scenes_redkitchen_first400"
HELD_OUT = "synthetic:seed=1000001"

# (step name, commands); each command is a list of arguments for python, run from the
# repository root; the benchmark command (the last one) gets --report.
FULL: list[tuple[str, list[list[str]]]] = [
    ("render", [["benchmarks/render.py", "--reps", "5"]]),
    ("slam", [["benchmarks/slam.py", "--data", f"{HELD_OUT},frames=100", ICL, "--frames", "60",
               "--methods", "gs4-1it", "gs4-5it", "baseline", "--out", "runs/bench_slam"]]),
    ("slam640", [["benchmarks/slam.py", "--resolutions", "640x480", "--frames", "60", "--data", f"{HELD_OUT},frames=100", ICL, TUM, SEVEN_SCENES,
                  "--methods", "gs4-1it", "gs4-5it", "baseline", "--out", "runs/bench_slam640"]]),
    ("memory", [["benchmarks/slam.py", "--memory", "1000", "--methods", "--out", "runs/bench_memory"]]),
    ("mapping", [["benchmarks/mapping.py", "ablation", "--stages"]]),
    ("mapping-timing", [["benchmarks/mapping.py", "timing", "--map-size", "100000"]]),
    ("mapping-oracle", [["benchmarks/mapping.py", "oracle", "--data", "synthetic:seed=1000000,frames=60", "--data", ICL, "--frames", "60"]]),
    ("mapping-oracle-refine", [["benchmarks/mapping.py", "oracle", "--data", "synthetic:seed=1000000,frames=60", "--data", ICL, "--frames", "60",
                                "--refine"]]),
    ("predictor", [["benchmarks/predictor.py", "--sizes", "320x240", "--threads", "2", "--scenes", "50"]]),
    ("predictor640", [["benchmarks/predictor.py", "--sizes", "640x480", "--threads", "2", "--scenes", "50"]]),
    ("predictor-real-sensor", [["benchmarks/predictor.py", "--sizes", "320x240", "--threads", "2", "--scenes", "50", "--stages", "2",
                                "--spec-extra", "noise=1,real_sensor=1"]]),
    ("predictor-turned", [["benchmarks/predictor.py", "--sizes", "320x240", "--threads", "2", "--scenes", "50", "--stages", "2",
                           "--roll", "0", "15", "30", "--zoom", "1.3", "1.5"]]),
    ("contact_sheet", [["benchmarks/contact_sheet.py"]]),
    ("tracking", [["benchmarks/tracking.py", "--synthetic-seeds", "1000000", "1000001", "1000002", "--feedback", "1"]]),
    ("optimiser", [["benchmarks/optimiser.py"]]),
    ("optimiser640", [["benchmarks/optimiser.py", "--skip-quality", "--width", "640", "--height", "480", "--views", "7",
                       "--gaussians", "25000", "--repeats", "3"]]),
    ("viewer", [["benchmarks/viewer.py", "--fps"]]),
    ("metrics_io", [["benchmarks/metrics_io.py"]]),
    ("synthetic", [["benchmarks/synth.py"]]),
    ("map_capacity", [["-m", "gs4.cli", "run", "--data", "synthetic:seed=900010,frames=30", "--width", "640", "--height", "480",
                       "--opt-iters", "5", "--out", "runs/capacity_900010", "--quiet", "--checkpoint-every", "0"],
                      ["benchmarks/map_capacity.py", "runs/capacity_900010/map.pt", "synthetic:seed=900010,frames=30"]]),
]

QUICK: list[tuple[str, list[list[str]]]] = [
    ("render", [["benchmarks/render.py", "--reps", "1", "--skip-reference"]]),
    ("slam", [["benchmarks/slam.py", "--data", f"{HELD_OUT},frames=8", "--frames", "8", "--methods", "gs4-1it", "--out", "runs/quick/slam"]]),
    ("memory", [["benchmarks/slam.py", "--memory", "20", "--methods", "--out", "runs/quick/memory"]]),
    ("mapping", [["benchmarks/mapping.py", "ablation", "--data", "synthetic:seed=1000000,frames=10"]]),
    ("mapping-timing", [["benchmarks/mapping.py", "timing", "--map-size", "20000", "--warm-frames", "5", "--repeats", "1"]]),
    ("mapping-oracle", [["benchmarks/mapping.py", "oracle", "--data", "synthetic:seed=1000000,frames=10"]]),
    ("predictor", [["benchmarks/predictor.py", "--sizes", "160x120", "--scenes", "1", "--frames", "10", "--offset", "5", "--stages", "2"]]),
    ("predictor-turned", [["benchmarks/predictor.py", "--sizes", "160x120", "--scenes", "1", "--frames", "10", "--offset", "5", "--stages", "2",
                           "--roll", "0", "20", "--zoom", "1.3"]]),
    ("tracking", [["benchmarks/tracking.py", "--no-icl", "--synthetic-seeds", "1000000", "--frames", "30", "--variants", "f2f", "tracking"]]),
    ("optimiser", [["benchmarks/optimiser.py", "--skip-quality", "--gaussians", "20000", "--repeats", "1"]]),
    ("viewer", [["benchmarks/viewer.py", "--gaussians", "20000", "--updates", "3"]]),
    ("metrics_io", [["benchmarks/metrics_io.py", "--gaussians", "20000", "--samples", "20000", "--repeat", "1"]]),
    ("synthetic", [["benchmarks/synth.py", "--parts", "speed", "--speed-scenes", "1", "--write-scenes", "1", "--out", "runs/quick/synthetic"]]),
    ("map_capacity", [["-m", "gs4.cli", "run", "--data", "synthetic:seed=900010,frames=10", "--out", "runs/quick/capacity", "--quiet",
                       "--checkpoint-every", "0"],
                      ["benchmarks/map_capacity.py", "runs/quick/capacity/map.pt", "synthetic:seed=900010,frames=10", "--rounds", "1"]]),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--full", action="store_true", help="the documented commands, into docs/results.md")
    mode.add_argument("--quick", action="store_true", help="toy sizes, into runs/results_quick.md")
    ap.add_argument("--results", type=Path, default=None, help="results file (default: docs/results.md with --full, runs/results_quick.md with --quick)")
    ap.add_argument("--only", nargs="+", default=None, metavar="STEP", help="run only these steps")
    ap.add_argument("--list", action="store_true", help="print the commands and exit")
    args = ap.parse_args()
    steps = FULL if args.full else QUICK
    names = [name for name, _ in steps]
    if args.only:
        unknown = sorted(set(args.only) - set(names))
        if unknown:
            ap.error(f"--only: unknown step(s) {', '.join(unknown)}; the steps are {', '.join(names)}")
        steps = [s for s in steps if s[0] in args.only]
    results = (args.results or (RESULTS if args.full else ROOT / "runs" / "results_quick.md")).resolve()
    env = dict(os.environ, OMP_WAIT_POLICY=os.environ.get("OMP_WAIT_POLICY", "PASSIVE"))
    failed: list[str] = []
    for name, commands in steps:
        runs = [[sys.executable, *cmd] for cmd in commands]
        runs[-1] += ["--report", str(results)]
        if args.list:
            for cmd in runs:
                shown = [os.path.relpath(a, ROOT) if a == str(results) else a for a in cmd[1:]]
                print(f"{name}: " + " ".join(shlex.quote(a) for a in ["python", *shown]))
            continue
        t0 = time.perf_counter()
        print(f"== {name}", flush=True)
        for cmd in runs:
            if subprocess.run(cmd, cwd=ROOT, env=env).returncode != 0:
                failed.append(name)
                print(f"== {name} FAILED: {' '.join(shlex.quote(a) for a in cmd[1:])}", flush=True)
                break
        else:
            print(f"== {name} done in {time.perf_counter() - t0:.0f} s", flush=True)
    if failed:
        print(f"failed steps: {', '.join(failed)} (their sections in {results} keep their previous figures)")
        return 1
    if not args.list:
        print(f"results in {results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
