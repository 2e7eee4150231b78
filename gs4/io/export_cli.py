"""``gs4 export --map MAP --out DIR [--measured-only]``: write map.ply and map_semantic.ply from a saved map."""

from __future__ import annotations

import argparse
from pathlib import Path

from gs4.errors import GS4Error
from gs4.io.mapfile import load_map
from gs4.io.ply import write_ply

MAP_PLY = "map.ply"
MAP_SEMANTIC_PLY = "map_semantic.ply"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of the ``export`` sub-command."""
    parser.add_argument("--map", required=True, type=Path, help="map file written by a run (gs4.io.save_map)")
    parser.add_argument("--out", required=True, type=Path, help="output folder (created if missing)")
    parser.add_argument("--measured-only", action="store_true",
                        help="leave out the far stand-ins for cells without depth (Gaussians.measured false): geometry only")


def export_map(map_path: Path, out_dir: Path, measured_only: bool = False) -> tuple[Path, Path]:
    """Write ``out_dir/map.ply`` and ``out_dir/map_semantic.ply`` from ``map_path``; returns both paths.

    measured_only: only the Gaussians placed from depth (``Gaussians.measured``).
    """
    gaussians, _ = load_map(map_path)
    if measured_only:
        gaussians = gaussians.select(gaussians.measured)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise GS4Error(f"{out_dir}: cannot create the output folder ({exc.strerror or exc})") from exc
    rgb_path = out_dir / MAP_PLY
    sem_path = out_dir / MAP_SEMANTIC_PLY
    write_ply(rgb_path, gaussians)
    write_ply(sem_path, gaussians, semantic=True)
    return rgb_path, sem_path


def run(args: argparse.Namespace) -> int:
    """Run ``gs4 export``; GS4Error propagates to the CLI, which prints it on one line."""
    rgb_path, sem_path = export_map(Path(args.map), Path(args.out), measured_only=args.measured_only)
    print(f"wrote {rgb_path} and {sem_path}")
    return 0
