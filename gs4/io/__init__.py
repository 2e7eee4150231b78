"""Files GS4 reads and writes: 3DGS PLY splats (with labels) and resumable map files."""

from gs4.io.mapfile import decode_trajectory, encode_trajectory, load_map, save_map
from gs4.io.ply import PLY_PROPERTIES, SH_C0, read_ply, write_ply

__all__ = [
    "PLY_PROPERTIES",
    "SH_C0",
    "write_ply",
    "read_ply",
    "save_map",
    "load_map",
    "encode_trajectory",
    "decode_trajectory",
]
