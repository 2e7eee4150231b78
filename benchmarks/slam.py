"""GS4 against the per-scene optimisation baseline, the way the paper's table compares them.

Runs ``gs4 run`` for each (sequence, resolution, method) and prints PSNR, SSIM, depth L1,
2D mIoU, ATE, Gaussian count and FPS side by side, plus the ratios the issue asks for
(GS4 5 iterations vs baseline: PSNR difference, Gaussian fraction, FPS ratio).

    python benchmarks/slam.py                       # held-out synthetic + ICL, 320x240
    python benchmarks/slam.py --resolutions 320x240 640x480 --frames 60
    python benchmarks/slam.py --resolutions 640x480 --frames 60 --data ../shared/data/icl_livingroom1_micro
    python benchmarks/slam.py --memory 1000          # RSS at 100 / 500 / 1000 frames

Each run's outputs stay under --out (metrics.json, plots, PLYs).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from report import Capture, add_report_argument, section_name

METHODS = {
    "gs4-1it": ["--opt-iters", "1"],
    "gs4-5it": ["--opt-iters", "5"],
    "baseline": ["--mapper", "baseline"],
}
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def run_one(data: str, method: str, res: str, frames: int, out: Path, tracker: str, overrides: list[str] = (), config: str | None = None) -> dict:
    w, h = res.split("x")
    cmd = [sys.executable, "-m", "gs4.cli", "run", "--data", data, "--width", w, "--height", h, "--tracker", tracker,
           "--out", str(out), "--quiet", "--checkpoint-every", "0", *METHODS[method]]
    if config:
        cmd += ["--config", config]
    for item in overrides:
        cmd += ["--set", item]
    if frames:
        cmd += ["--frames", str(frames)]
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE")
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if r.returncode != 0:
        print(f"FAILED {method} {data} {res}: {r.stderr.strip()[-400:]}", file=sys.stderr)
        return {}
    m = json.loads((out / "metrics.json").read_text())
    m["bench_seconds"] = time.perf_counter() - t0
    return m


def fmt(v, p=2):
    return "-" if v is None else (f"{v:.{p}f}" if isinstance(v, float) else str(v))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="*", default=["synthetic:seed=1000001,frames=100", str(SHARED / "icl_livingroom1_micro")])
    ap.add_argument("--resolutions", nargs="*", default=["320x240"])
    ap.add_argument("--methods", nargs="*", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--frames", type=int, default=0, help="frames per sequence (0 = all)")
    ap.add_argument("--tracker", default="open3d", choices=("open3d", "gt"))
    ap.add_argument("--out", default="runs/bench_slam")
    ap.add_argument("--config", default=None, help="system config for every run (default static_configs/base.yaml)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override passed to every gs4 run, e.g. --set tracker.edge_search=inline (repeatable)")
    ap.add_argument("--memory", type=int, default=0, help="also run GS4 over a synthetic sequence of this many frames and print RSS")
    ap.add_argument("--name", default="", help="suffix of the report section (a run over other data)")
    add_report_argument(ap)
    args = ap.parse_args()
    rep = Capture(args.report, section_name("slam", *(args.resolutions if args.methods else ()), Path(args.config).stem if args.config else "",
                                            *args.set, f"memory{args.memory}" if args.memory else "",
                                            f"{args.tracker}_tracker" if args.tracker != "open3d" else "", args.name),
                  title="GS4 against the per-scene baseline" if args.methods else "A long run: memory")
    out = Path(args.out)
    rows = []
    for data in args.data:
        for res in args.resolutions:
            results = {}
            for method in args.methods:
                tag = f"{Path(data).name if '/' in data else data.replace(':', '_').replace(',', '_')}_{res}_{method}"
                m = run_one(data, method, res, args.frames, out / tag, args.tracker, args.set, args.config)
                if m:
                    results[method] = m
                    rows.append((data, res, method, m))
                    print(f"{Path(data).name or data:>40} {res:>8} {method:>9}: PSNR {fmt(m['psnr'])} SSIM {fmt(m['ssim'], 3)} "
                          f"depthL1 {fmt(m['depth_l1_cm'])} cm mIoU {fmt(m['miou_2d'], 1)} ATE {fmt(m['ate_rmse_cm'])} cm "
                          f"N {m['num_gaussians']} FPS {fmt(m['fps'])}", flush=True)
            if "gs4-5it" in results and "baseline" in results:
                g, b = results["gs4-5it"], results["baseline"]
                print(f"{'':>40} {res:>8} gs4-5it vs baseline: dPSNR {g['psnr'] - b['psnr']:+.2f} dB, "
                      f"Gaussians {100 * g['num_gaussians'] / max(b['num_gaussians'], 1):.1f} %, FPS x{g['fps'] / b['fps']:.1f}", flush=True)
    print()
    print("| data | resolution | method | PSNR | SSIM | depth L1 (cm) | mIoU 2D | ATE (cm) | Gaussians | FPS |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for data, res, method, m in rows:
        name = Path(data).name if "/" in data else data
        print(f"| {name} | {res} | {method} | {fmt(m['psnr'])} | {fmt(m['ssim'], 3)} | {fmt(m['depth_l1_cm'])} | {fmt(m['miou_2d'], 1)} | "
              f"{fmt(m['ate_rmse_cm'])} | {m['num_gaussians']} | {fmt(m['fps'])} |")
    if args.memory:
        m = run_one(f"synthetic:seed=1000002,frames={args.memory}", "gs4-1it", "320x240", 0, out / f"memory_{args.memory}", args.tracker, args.set, args.config)
        if m:
            print(f"\nRSS over {args.memory} frames (MB): " + ", ".join(f"{k}: {fmt(v, 0)}" for k, v in m["rss_mb"].items())
                  + f"; Gaussians {m['num_gaussians']}; FPS {fmt(m['fps'])}")
    rep.write()
    return 0


if __name__ == "__main__":
    sys.exit(main())
