"""Where a run's time goes: ``gs4 run`` per sequence, its FPS, PSNR, ATE and seconds per stage,
for one or more variants side by side (an A/B of a change on the same machine, in one go).

A variant is ``NAME=ROOT:KEY=VALUE,KEY=VALUE``: the checkout whose ``gs4`` runs (ROOT,
default this one; e.g. a worktree of the commit before a change) and config overrides
(``--set`` items). Both parts are optional: ``now``, ``before=../wt-base``,
``full=:optimiser.loss_downsample=1``. The variants of one sequence run one after another
while holding the benchmark lock (``--lock``, default /tmp/gs4-bench.lock, so timings of
other jobs that take it do not collide with them), each sequence in a lock of its own. Each
checkout's numba kernels are compiled into its cache first (``python -m gs4.warmup``: numba
caches next to the source files, so a new worktree starts cold), so that no run pays for it.

    python benchmarks/stage_profile.py                                  # 640x480, 60 frames, 1 iteration
    python benchmarks/stage_profile.py --variant before=../wt-base --variant now
    python benchmarks/stage_profile.py --resolution 320x240 --opt-iters 1
    python benchmarks/stage_profile.py --opt-iters 5 --data ../shared/data/icl_livingroom1_micro

FPS = frames / wall time of the frame loop and the end-of-run optimisation (``gs4 run``'s
figure); ``evaluation`` runs after it and is not in the FPS.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

from report import Capture, add_report_argument, section_name

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
HELD_OUT = "synthetic:seed=1000003"
DEFAULT_DATA = [
    str(SHARED / "icl_livingroom1_micro"),
    HELD_OUT,
    str(SHARED / "rgbd_dataset_freiburg1_rpy_first120"),
    str(SHARED / "7scenes_redkitchen_first400"),
]
STAGES = ("tracking", "prediction", "mapping", "optimisation")


def parse_variant(text: str) -> tuple[str, Path, list[str]]:
    """``NAME=ROOT:K=V,K=V`` -> (name, root, ["K=V", ...])."""
    name, _, rest = text.partition("=")
    root, _, sets = rest.partition(":")
    if not name:
        raise argparse.ArgumentTypeError(f"--variant {text!r}: expected NAME[=ROOT][:KEY=VALUE,...]")
    path = Path(root).resolve() if root else ROOT
    if not (path / "gs4" / "cli.py").is_file():
        raise argparse.ArgumentTypeError(f"--variant {text!r}: {path} is not a GS4 checkout (no gs4/cli.py)")
    return name, path, [s for s in sets.split(",") if s]


def data_spec(data: str, args) -> str:
    """A synthetic scene is written to disk first, at the run's size and length (TUM layout),
    so that its runs read frames as they do a recording's instead of ray casting them inside
    the timed loop."""
    if not data.startswith("synthetic:"):
        return str(Path(data).resolve()) if Path(data).exists() else data
    from gs4.data.synthetic.spec import parse_spec
    from gs4.data.synthetic.writer import write_scene

    text = data[len("synthetic:"):]
    for key, value in (("width", args.width), ("height", args.height), ("frames", args.frames)):
        if f"{key}=" not in text:
            text += f",{key}={value}"
    spec = parse_spec(text)
    return str(write_scene(spec, Path(args.out) / "data" / re.sub(r"[^A-Za-z0-9.]+", "_", text)))


def short(data: str) -> str:
    return Path(data).name if "/" in data else data.replace("synthetic:", "synthetic ")


@contextlib.contextmanager
def locked(path: str):
    if not path:
        yield
        return
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def run_one(root: Path, data: str, args, sets: list[str], out: Path) -> dict:
    cmd = [sys.executable, "-m", "gs4.cli", "run", "--data", data, "--width", str(args.width), "--height", str(args.height),
           "--frames", str(args.frames), "--opt-iters", str(args.opt_iters), "--threads", str(args.threads),
           "--out", str(out), "--quiet", "--checkpoint-every", "0"]
    for item in [*args.set, *sets]:
        cmd += ["--set", item]
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE", PYTHONPATH=str(root))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=root)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        print(f"FAILED {data} in {root}: {r.stderr.strip()[-600:]}", file=sys.stderr, flush=True)
        return {}
    m = json.loads((out / "metrics.json").read_text())
    # CPU seconds of the whole process (start-up, run, evaluation, export): less sensitive
    # than wall time to other jobs on the machine.
    m["cpu_seconds"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return m


def fmt(v, p=2) -> str:
    return "-" if v is None else f"{v:.{p}f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="*", default=DEFAULT_DATA)
    ap.add_argument("--resolution", default="640x480")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--opt-iters", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--variant", action="append", type=parse_variant, default=[], metavar="NAME[=ROOT][:KEY=VALUE,...]")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override for every variant")
    ap.add_argument("--lock", default="/tmp/gs4-bench.lock", help="lock file held per sequence ('' = none)")
    ap.add_argument("--out", default="runs/stage_profile")
    ap.add_argument("--name", default="", help="suffix of the report section (a run over other data or variants)")
    add_report_argument(ap)
    args = ap.parse_args()
    args.width, args.height = (int(x) for x in args.resolution.split("x"))
    args.out = str(Path(args.out).resolve())
    variants = args.variant or [parse_variant("now")]
    rep = Capture(args.report, section_name("stage_profile", args.resolution, f"{args.opt_iters}it", *args.set, args.name),
                  title=f"Where the time goes: {args.resolution}, {args.opt_iters} iteration{'s' if args.opt_iters != 1 else ''}, "
                        f"{args.frames} frames, {args.threads} threads")
    for root in dict.fromkeys(root for _, root, _ in variants):
        subprocess.run([sys.executable, "-m", "gs4.warmup"], cwd=root, env=dict(os.environ, PYTHONPATH=str(root)),
                       check=True, capture_output=True)
    rows = []
    for data in args.data:
        spec = data_spec(data, args)
        with locked(args.lock):
            for name, root, sets in variants:
                tag = f"{short(data).replace(' ', '_').replace('=', '').replace(',', '_')}_{name}"
                t0 = time.perf_counter()
                m = run_one(root, spec, args, sets, Path(args.out) / tag)
                if not m:
                    continue
                s = m["seconds_per_stage"]
                rows.append((short(data), name, m))
                print(f"{short(data):>36} {name:>10}: FPS {fmt(m['fps'])} PSNR {fmt(m['psnr'])} ATE {fmt(m.get('ate_rmse_cm'))} cm mIoU {fmt(m.get('miou_2d'), 1)} wall {fmt(m['wall_seconds'], 1)} s "
                      + " ".join(f"{k} {fmt(s.get(k), 1)}" for k in STAGES)
                      + f" | CPU {fmt(m['cpu_seconds'], 1)} s | Gaussians {m['num_gaussians']} optimisation runs {len(m['optimised_at'])} + final"
                      f" | load {os.getloadavg()[0]:.1f} ({time.perf_counter() - t0:.0f} s)", flush=True)
    print()
    print("| data | variant | FPS | PSNR | ATE (cm) | wall (s) | " + " | ".join(f"{k} (s)" for k in STAGES) + " | other (s) | process CPU (s) | Gaussians |")
    print("| --- | --- | --- | --- | --- | --- | " + " | ".join("---" for _ in STAGES) + " | --- | --- | --- |")
    for data, name, m in rows:
        s = m["seconds_per_stage"]
        other = m["wall_seconds"] - sum(s.get(k, 0.0) for k in STAGES)
        print(f"| {data} | {name} | {fmt(m['fps'])} | {fmt(m['psnr'])} | {fmt(m.get('ate_rmse_cm'))} | {fmt(m['wall_seconds'], 1)} | "
              + " | ".join(fmt(s.get(k), 1) for k in STAGES) + f" | {fmt(other, 1)} | {fmt(m['cpu_seconds'], 1)} | {m['num_gaussians']} |")
    print("\nother = reading / resizing frames and the run loop; process CPU = user + system seconds of the whole `gs4 run` "
          "(start-up and evaluation included), a cross-check on a loaded machine; variants: "
          + "; ".join(f"{n} = {os.path.relpath(r, ROOT)}{' with ' + ', '.join(s) if s else ''}" for n, r, s in variants))
    rep.write()
    return 0


if __name__ == "__main__":
    sys.exit(main())
