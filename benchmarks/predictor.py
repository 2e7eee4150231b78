"""Gaussian Prediction Model vs the non-learned back-projection predictor: rendering quality, mIoU, Gaussian count, time.

    OMP_WAIT_POLICY=PASSIVE python benchmarks/predictor.py [--checkpoint checkpoints/predictor.pt ...]
        [--scenes 50] [--frames 30] [--offset 15] [--sizes 320x240 640x480] [--spec-extra noise=1]
        [--json out.json] [--per-class] [--time-only [--reps 20]] [--roll 0 15 30] [--zoom 1 1.3]

Data: held-out synthetic scenes (seeds 1_000_000 + i, never trained on; generated at the
largest size and resized, three frame pairs each; ``--spec-extra`` adds spec keys such as
``real_sensor=1``), zero-shot ICL living room (``icl_livingroom1_micro``, reference
poses; input and +offset frames), and the TUM / NYU / SUN single frames (input view only).
For every size and stage 2, 3, 4 it prints, for the learned model and the back-projection
predictor ("backproj": one isotropic Gaussian per token at its back-projected pixel), PSNR
and depth L1 (cm) at the input view and at the view ``offset`` frames later (co-visible
pixels only), 2D mIoU of the rendered semantics at the input view (synthetic; "mIoU" over
the classes in the ground truth or the prediction, "mIoUgt" over the ground-truth classes
only, and pixel accuracy "pxacc"; every class's pixels are pooled over all frames, and over
few scenes a class that one scene shows and the model misses there scores 0, so the mean is
low and moves by several points from one set of scenes to the next: use dozens), Gaussians
per frame, and the time of one ``predict`` call on 2 threads. For a model with several
Gaussians per token (``subdivide`` g > 1) a second back-projection predictor, "backproj/g"
(one Gaussian per cell of stride S / g: as many Gaussians as the model), is evaluated too.
With several ``--checkpoint`` every one is evaluated on the same frames, its rows named by its
file's stem (e.g. to compare a new checkpoint with the shipped one side by side). ``--per-class`` adds,
for the learned model on the synthetic scenes, every class's ground-truth and predicted pixel
counts and IoU (a class predicted but absent shows 0 ground-truth pixels and IoU 0).
``--time-only`` measures only the ``predict`` time of each checkpoint on the first held-out
frame (every size and stage; the checkpoints' calls interleaved, so a load change on a
shared box hits them alike; median of ``--reps``): for a speed A/B under a lock.
``--roll`` and ``--zoom`` evaluate only the held-out synthetic scenes, once per angle
(degrees) with every frame as its camera would have seen it rolled about its optical axis, and
once per factor with its focal lengths scaled (> 1: cropped about the principal point and
enlarged, things larger as in a close-up) (:func:`gs4.train.samples.turn_views`; what the
original did not see is missing depth and labels): the synthetic camera paths roll by a few
degrees, hand-held cameras by tens.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from report import Capture, add_report_argument, section_name

from gs4.data import Frame, open_sequence, resize_frame
from gs4.data.single import shared_single_frames
from gs4.metrics import class_iou
from gs4.models import BackprojectionPredictor, load_predictor
from gs4.models.inference import MISSING_DEPTH
from gs4.train.evaluation import evaluate_frames, scene_frame_pairs
from gs4.train.predictor_config import PredictorDataConfig
from gs4.train.samples import turn_views

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def held_out_pairs(scenes: int, frames: int, width: int, height: int, offset: int, sizes: list[tuple[int, int]], cache: str,
                   spec_extra: str = "noise=1") -> dict:
    cfg = PredictorDataConfig(cache_dir=cache, frames_per_scene=frames, width=width, height=height, spec_extra=spec_extra)
    out: dict = {s: [] for s in sizes}
    for i in range(scenes):
        seed = 1_000_000 + i
        sc = cfg.cache().load(cfg.spec(seed))
        for w, h in sizes:
            out[(w, h)] += scene_frame_pairs(sc, w, h, offset, step=5)
    return out


def icl_pairs(offset: int, sizes: list[tuple[int, int]], every: int = 30) -> dict:
    seq = open_sequence(SHARED / "icl_livingroom1_micro")
    idx = list(range(0, len(seq) - offset, every))
    frames = {i: seq[i] for i in set(idx + [i + offset for i in idx])}
    return {(w, h): [(resize_frame(frames[i], w, h), resize_frame(frames[i + offset], w, h)) for i in idx] for w, h in sizes}


def single_pairs(sizes: list[tuple[int, int]]) -> dict:
    frames = shared_single_frames(SHARED)
    return {(w, h): [(resize_frame(f, w, h), None) for f in frames.values()] for w, h in sizes}


def turned(frame: Frame, roll_deg: float = 0.0, zoom: float = 1.0) -> Frame:
    """The frame its camera would have shown rolled by ``roll_deg`` about its optical axis,
    with its focal lengths scaled by ``zoom``."""
    if roll_deg == 0 and zoom == 1:
        return frame
    labels = frame.labels[None] if frame.labels is not None else np.zeros((1, *frame.depth.shape), np.uint8)
    T = frame.T_world_camera if frame.T_world_camera is not None else np.eye(4)
    rgb, depth, lab, K, T2 = turn_views(frame.rgb[None], frame.depth[None], labels, frame.K, T[None], roll_deg, zoom)
    return dataclasses.replace(frame, rgb=rgb[0], depth=depth[0], K=K, labels=lab[0] if frame.labels is not None else None,
                               T_world_camera=T2[0] if frame.T_world_camera is not None else None)


def time_predict(model, frame, stage: int, reps: int = 10) -> float:
    model.predict(frame, stage=stage)
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        model.predict(frame, stage=stage)
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)) * 1000.0


def time_interleaved(models: list[tuple[str, object]], frame, stage: int, reps: int) -> dict[str, float]:
    """Median ms of one ``predict`` per model, the models' calls taking turns."""
    for _, m in models:
        m.predict(frame, stage=stage)
    ts: dict[str, list[float]] = {tag: [] for tag, _ in models}
    for _ in range(reps):
        for tag, m in models:
            t = time.perf_counter()
            m.predict(frame, stage=stage)
            ts[tag].append(time.perf_counter() - t)
    return {tag: float(np.median(v)) * 1000.0 for tag, v in ts.items()}


def print_per_class(conf: torch.Tensor, names: list[str]) -> None:
    """Per-class ground-truth / predicted pixels and IoU of a pooled confusion matrix [C, C]."""
    iou = class_iou(conf)
    for c, name in enumerate(names):
        if float(conf[c].sum()) or float(conf[:, c].sum()):
            print(f"    {name:16s} gt {int(conf[c].sum()):9d}  predicted {int(conf[:, c].sum()):9d}  IoU {float(iou[c]) * 100:5.1f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", nargs="+", default=[None], help="predictor checkpoints (default the shipped one)")
    ap.add_argument("--scenes", type=int, default=50, help="held-out synthetic scenes (rendered into --cache on first use)")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--offset", type=int, default=15)
    ap.add_argument("--sizes", nargs="+", default=["320x240", "640x480"])
    ap.add_argument("--stages", nargs="+", type=int, default=[2, 3, 4])
    ap.add_argument("--backproj-radius", type=float, default=0.7,
                    help="back-projection predictor's radius as a fraction of the token footprint (0.7: best on the validation seeds)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cache", default=".cache/predictor_scenes")
    ap.add_argument("--spec-extra", default="noise=1", help="extra synthetic spec keys of the held-out scenes (e.g. noise=1,real_sensor=1)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--runtime", default="auto", choices=["auto", "torch", "onnxruntime"],
                    help="what runs the backbones (auto: ONNX Runtime on CPU when installed)")
    ap.add_argument("--missing-depth", choices=MISSING_DEPTH, default=None,
                    help="cells without valid depth (InferenceConfig.missing_depth; default: the checkpoint's)")
    ap.add_argument("--per-class", action="store_true", help="per-class pixel counts and IoU of the learned model (synthetic)")
    ap.add_argument("--time-only", action="store_true", help="only the predict time of each checkpoint, interleaved (see the docstring)")
    ap.add_argument("--reps", type=int, default=20, help="timed calls per checkpoint with --time-only")
    ap.add_argument("--roll", nargs="+", type=float, default=None,
                    help="only the held-out synthetic scenes, with every frame rolled by each of these angles (degrees; see the docstring)")
    ap.add_argument("--zoom", nargs="+", type=float, default=None,
                    help="only the held-out synthetic scenes, with every frame's focal lengths scaled by each of these factors")
    add_report_argument(ap)
    args = ap.parse_args()
    if args.frames <= args.offset:
        ap.error(f"--frames {args.frames}: a scene needs more frames than --offset {args.offset} (each input frame is paired with the frame --offset later)")
    if len(args.checkpoint) > 1 and len({Path(c).stem for c in args.checkpoint}) < len(args.checkpoint):
        ap.error(f"--checkpoint: the files need different names (their rows are named by them): {args.checkpoint}")
    turning = args.roll is not None or args.zoom is not None
    if turning and args.time_only:
        ap.error("--roll / --zoom and --time-only: --time-only measures time only, on one frame as recorded")
    if args.roll is not None and any(not -180.0 <= a <= 180.0 for a in args.roll):
        ap.error(f"--roll {args.roll}: expected angles in degrees within [-180, 180]")
    if args.zoom is not None and any(not 0.25 <= z <= 4.0 for z in args.zoom):
        ap.error(f"--zoom {args.zoom}: expected focal-length factors within [0.25, 4]")
    stems = [Path(c).stem for c in args.checkpoint if c]
    extra = args.spec_extra if args.spec_extra != "noise=1" else ""
    # --time-only times one frame of the first scene: only that scene is read.
    scenes = 1 if args.time_only else args.scenes
    rep = Capture(args.report, section_name("predictor", "time" if args.time_only else "", *args.sizes, "" if args.time_only else f"{scenes}scenes",
                                            *stems, extra, "roll" if args.roll is not None else "", "zoom" if args.zoom is not None else "",
                                            args.missing_depth or "",
                                            f"{args.threads}threads" if args.threads != 2 else ""),
                  title=", ".join(["Gaussian Prediction Model", *args.sizes] + ([extra] if extra else [])
                                  + ([f"rolled by {' / '.join(f'{a:g}' for a in args.roll)} degrees"] if args.roll is not None else [])
                                  + ([f"zoomed by {' / '.join(f'{z:g}' for z in args.zoom)}"] if args.zoom is not None else [])))
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    torch.set_num_threads(args.threads)
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes]
    big = max(sizes)
    learned = []
    for c in args.checkpoint:
        model = load_predictor(c, runtime=args.runtime)
        if args.missing_depth is not None:
            model.inference = dataclasses.replace(model.inference, missing_depth=args.missing_depth)
        learned.append((Path(c).stem if len(args.checkpoint) > 1 else "learned", model))
    base = BackprojectionPredictor(model.num_classes, model.feature_dim, radius_factor=args.backproj_radius)
    g = model.config.subdivide
    contenders = learned + [("backproj", base)]
    if g > 1:
        contenders.append((f"backproj/{g}", BackprojectionPredictor(model.num_classes, model.feature_dim, radius_factor=args.backproj_radius, subdivide=g)))
    held_out = held_out_pairs(scenes, args.frames, big[0], big[1], args.offset, sizes, args.cache, args.spec_extra)
    if args.time_only:
        print(f"uptime load: {os.getloadavg()}; backbones run in {model.runtime}; {args.threads} threads; median of {args.reps} interleaved calls")
        print("| size | stage | " + " | ".join(f"{tag} ms" for tag, _ in learned) + " |")
        print("| --- | --- | " + " | ".join("---" for _ in learned) + " |")
        for size in sizes:
            for stage in args.stages:
                ms = time_interleaved(learned, held_out[size][0][0], stage, args.reps)
                print(f"| {size[0]}x{size[1]} | {stage} | " + " | ".join(f"{ms[tag]:.1f}" for tag, _ in learned) + " |", flush=True)
        rep.write()
        return 0
    if turning:
        turns = [(f"roll {a:g}", a, 1.0) for a in args.roll or []] + [(f"zoom {z:g}", 0.0, z) for z in args.zoom or []]
        sets = {f"synthetic held-out, {tag}": {size: [(turned(f, a, z), turned(nv, a, z) if nv is not None else None) for f, nv in pairs]
                                               for size, pairs in held_out.items()}
                for tag, a, z in turns}
    else:
        sets = {
            "synthetic held-out": held_out,
            "ICL (zero-shot)": icl_pairs(args.offset, sizes),
            "TUM/NYU/SUN single (zero-shot)": single_pairs(sizes),
        }
    results = []
    hdr = f"{'data':32s} {'size':8s} st {'model':10s} {'PSNR in':>8s} {'dL1 in':>7s} {'PSNR nv':>8s} {'dL1 nv':>7s} {'mIoU':>6s} {'mIoUgt':>6s} {'pxacc':>6s} {'N':>6s} {'ms':>6s}"
    print(f"uptime load: {os.getloadavg()}  (timings on a shared 2-core box may be inflated); backbones run in {model.runtime}")
    print(hdr)
    for name, by_size in sets.items():
        for size in sizes:
            pairs = by_size[size]
            for stage in args.stages:
                for tag, pred in contenders:
                    is_learned = any(pred is m for _, m in learned)
                    conf: list = []
                    ev = evaluate_frames(pred, pairs, stage, args.offset, confusion_out=conf)
                    ms = time_predict(pred, pairs[0][0], stage, reps=5) if name.startswith("synthetic") else float("nan")
                    row = {"data": name, "size": f"{size[0]}x{size[1]}", "stage": stage, "model": tag, "ms": ms, **ev}
                    results.append(row)
                    f = lambda k: ev.get(k, float("nan"))  # noqa: E731
                    print(f"{name:32s} {row['size']:8s} {stage:2d} {tag:10s} {f('psnr_in'):8.2f} {f('depth_l1_in_cm'):7.2f} "
                          f"{f('psnr_novel'):8.2f} {f('depth_l1_novel_cm'):7.2f} {f('miou_in') if is_learned else float('nan'):6.1f} "
                          f"{f('miou_gt_in') if is_learned else float('nan'):6.1f} {f('pixel_acc_in') if is_learned else float('nan'):6.1f} "
                          f"{f('gaussians'):6.0f} {ms:6.1f}", flush=True)
                    if args.per_class and is_learned and conf:
                        print_per_class(conf[0], pred.config.class_names)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    rep.write()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
