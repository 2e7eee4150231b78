"""The 20 ScanNet benchmark classes, their palette and the id for "unlabelled"."""

import numpy as np

SCANNET20_CLASSES: tuple[str, ...] = (
    "wall",
    "floor",
    "cabinet",
    "bed",
    "chair",
    "sofa",
    "table",
    "door",
    "window",
    "bookshelf",
    "picture",
    "counter",
    "desk",
    "curtain",
    "refrigerator",
    "shower curtain",
    "toilet",
    "sink",
    "bathtub",
    "otherfurniture",
)

#: Label id of pixels that carry no class (no surface, or not annotated).
UNLABELLED: int = 255

#: ScanNet benchmark colours for the 20 classes, in class-id order. [20, 3] uint8
SCANNET20_PALETTE: np.ndarray = np.array(
    [
        (174, 199, 232),  # wall
        (152, 223, 138),  # floor
        (31, 119, 180),  # cabinet
        (255, 187, 120),  # bed
        (188, 189, 34),  # chair
        (140, 86, 75),  # sofa
        (255, 152, 150),  # table
        (214, 39, 40),  # door
        (197, 176, 213),  # window
        (148, 103, 189),  # bookshelf
        (196, 156, 148),  # picture
        (23, 190, 207),  # counter
        (247, 182, 210),  # desk
        (219, 219, 141),  # curtain
        (255, 127, 14),  # refrigerator
        (158, 218, 229),  # shower curtain
        (44, 160, 44),  # toilet
        (112, 128, 144),  # sink
        (227, 119, 194),  # bathtub
        (82, 84, 163),  # otherfurniture
    ],
    dtype=np.uint8,
)


def colorize_labels(labels: np.ndarray, palette: np.ndarray = SCANNET20_PALETTE) -> np.ndarray:
    """Map class ids to palette colours; unlabelled (or out-of-range) ids become black.

    labels: [...] integer ids. Returns [..., 3] uint8.
    """
    labels = np.asarray(labels)
    out = np.zeros(labels.shape + (3,), dtype=np.uint8)
    valid = (labels >= 0) & (labels < len(palette))
    out[valid] = palette[labels[valid]]
    return out
