"""``gs4 synth``: write built-in synthetic scenes to disk as TUM-layout folders.

    gs4 synth --out DIR --scenes N [--frames F] [--width W --height H] [--workers K]
              [--first-seed S] [--spec KEY=VALUE,...]

Also runnable as ``python -m gs4.data.synthetic.cli``. Seeds run from ``--first-seed``;
seeds >= 1_000_000 are the held-out evaluation scenes (never train on them). ``--spec``
sets the other scene keys (room, noise switches, fps, speed; see
``gs4.data.synthetic.spec``); ``--frames/--width/--height`` win over the same keys there.
"""

from __future__ import annotations

import argparse
import sys
import time

from gs4.data.synthetic.spec import HELD_OUT_SEED_START, SyntheticSpec, parse_spec
from gs4.data.synthetic.writer import write_dataset
from gs4.errors import ConfigError, GS4Error


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``gs4 synth``."""
    parser.add_argument("--out", required=True, help="output folder (one scene_SSSSSSS/ folder per scene)")
    parser.add_argument("--scenes", type=int, required=True, help="number of scenes")
    parser.add_argument("--frames", type=int, default=100, help="frames per scene (default 100)")
    parser.add_argument("--width", type=int, default=320, help="image width (default 320)")
    parser.add_argument("--height", type=int, default=240, help="image height (default 240)")
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU count)")
    parser.add_argument("--first-seed", type=int, default=0, help="seed of the first scene (default 0)")
    parser.add_argument("--spec", default="", help="other scene keys, e.g. room=kitchen,noise=0 (default: random rooms, all effects on)")


def run(args: argparse.Namespace) -> int:
    """Write the scenes; returns the exit code. Bad input raises a GS4Error."""
    base = parse_spec(args.spec) if args.spec.strip() else SyntheticSpec()
    if args.spec.strip() and "seed=" in args.spec.replace(" ", ""):
        raise ConfigError("gs4 synth: --spec must not set 'seed'; use --first-seed (scenes take consecutive seeds)")
    last = args.first_seed + args.scenes - 1
    if last >= HELD_OUT_SEED_START:
        print(f"note: seeds {max(args.first_seed, HELD_OUT_SEED_START)}..{last} are held-out evaluation scenes; never train on them", file=sys.stderr)
    t0 = time.perf_counter()
    paths = write_dataset(
        args.out,
        scenes=args.scenes,
        frames=args.frames,
        width=args.width,
        height=args.height,
        workers=args.workers,
        first_seed=args.first_seed,
        base=base,
        progress=True,
    )
    secs = time.perf_counter() - t0
    print(f"wrote {len(paths)} scenes x {args.frames} frames at {args.width}x{args.height} to {args.out} in {secs:.1f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="gs4 synth", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except GS4Error as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
