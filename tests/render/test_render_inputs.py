"""Bad input raises RenderInputError naming the argument and its shape."""

import pytest
import torch

from gs4.errors import GS4Error, RenderInputError
from gs4.render import rasterize


@pytest.fixture
def args(random_scene):
    scene, w, h = random_scene(10, 0)
    return scene, w, h


NAMES = ("means", "quats", "scales", "opacities", "colors", "viewmats", "Ks")


@pytest.mark.parametrize(
    "index, bad, shape_text",
    [
        (0, torch.zeros(10, 2), "[10, 2]"),
        (1, torch.zeros(10, 3), "[10, 3]"),
        (2, torch.zeros(9, 3), "[9, 3]"),
        (3, torch.zeros(10, 1), "[10, 1]"),
        (4, torch.zeros(10), "[10]"),
        (5, torch.zeros(1, 3, 4), "[1, 3, 4]"),
        (6, torch.zeros(3, 3), "[3, 3]"),
    ],
)
def test_wrong_shapes_name_the_argument(args, index, bad, shape_text):
    scene, w, h = args
    scene[index] = bad
    with pytest.raises(RenderInputError) as info:
        rasterize(*scene, w, h)
    assert NAMES[index] in str(info.value) and shape_text in str(info.value)


def test_view_count_mismatch(args):
    scene, w, h = args
    scene[6] = scene[6].repeat(2, 1, 1)
    with pytest.raises(RenderInputError, match=r"viewmats \[1, 4, 4\] and Ks \[2, 3, 3\]"):
        rasterize(*scene, w, h)


@pytest.mark.parametrize("index", range(7))
def test_non_finite_values(args, index):
    scene, w, h = args
    scene[index] = scene[index].clone()
    scene[index].view(-1)[0] = float("nan")
    with pytest.raises(RenderInputError, match=NAMES[index] + r" \[.*\] holds 1 non-finite"):
        rasterize(*scene, w, h)


def test_dtypes(args):
    scene, w, h = args
    with pytest.raises(RenderInputError, match="means must be float32 or float64, got torch.int64"):
        rasterize(scene[0].long(), *scene[1:], w, h)
    with pytest.raises(RenderInputError, match="colors has dtype torch.float64, expected torch.float32"):
        rasterize(*scene[:4], scene[4].double(), *scene[5:], w, h)
    with pytest.raises(RenderInputError, match="quats must be a torch.Tensor"):
        rasterize(scene[0], scene[1].numpy(), *scene[2:], w, h)


def test_values_and_options(args):
    scene, w, h = args
    with pytest.raises(RenderInputError, match="opacities must lie in"):
        rasterize(*scene[:3], scene[3] + 2.0, *scene[4:], w, h)
    with pytest.raises(RenderInputError, match="scales must be >= 0"):
        rasterize(*scene[:2], -scene[2], *scene[3:], w, h)
    with pytest.raises(RenderInputError, match="width must be a positive int, got 0"):
        rasterize(*scene, 0, h)
    with pytest.raises(RenderInputError, match="height must be a positive int, got 2.5"):
        rasterize(*scene, w, 2.5)
    with pytest.raises(RenderInputError, match="near_plane"):
        rasterize(*scene, w, h, near_plane=1.0, far_plane=0.5)
    with pytest.raises(RenderInputError, match="backend must be one of"):
        rasterize(*scene, w, h, backend="opengl")
    assert issubclass(RenderInputError, GS4Error) and issubclass(RenderInputError, ValueError)


def test_cuda_backend_on_cpu_tensors(args):
    scene, w, h = args
    with pytest.raises(RenderInputError, match="backend 'cuda' needs tensors on a CUDA device"):
        rasterize(*scene, w, h, backend="cuda")
