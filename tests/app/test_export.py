"""Export file names resolve under the run's output folder; everything else is refused."""

from __future__ import annotations

import os

import pytest

from app.export import ExportPathError, check_inside, resolve_export_target
from gs4.errors import GS4Error


def test_plain_and_nested_names(tmp_path):
    out = tmp_path / "run"
    assert resolve_export_target(out, "map.ply") == (out.resolve(), "map")
    assert out.is_dir()  # created on demand
    assert resolve_export_target(out, "  scene1  ") == (out.resolve(), "scene1")
    assert resolve_export_target(out, "exports/a/b.PLY") == (out.resolve() / "exports" / "a", "b")
    assert resolve_export_target(out, str(out / "abs.ply")) == (out.resolve(), "abs")
    assert resolve_export_target(out, "./x.ply") == (out.resolve(), "x")


@pytest.mark.parametrize(
    "name, message",
    [
        ("../x.ply", "'..'"),
        ("a/../../x.ply", "'..'"),
        ("a/..", "'..'"),
        ("", "empty"),
        ("   ", "empty"),
        ("sub/", "names a folder"),
        (".ply", "no usable stem"),
        ("a\x00b", "NUL"),
    ],
)
def test_refused_names(tmp_path, name, message):
    with pytest.raises(ExportPathError, match=message):
        resolve_export_target(tmp_path / "run", name)


def test_absolute_paths_elsewhere_are_refused(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(ExportPathError, match="outside the output folder"):
        resolve_export_target(out, str(tmp_path / "elsewhere.ply"))
    with pytest.raises(ExportPathError, match="outside the output folder"):
        resolve_export_target(out, "/etc/passwd")
    # The error is the project's own, and a ValueError.
    assert issubclass(ExportPathError, GS4Error) and issubclass(ExportPathError, ValueError)


def test_symlinks_escaping_the_folder_are_refused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    outside = tmp_path / "outside"
    outside.mkdir()
    os.symlink(outside, out / "link_dir")
    os.symlink(outside / "target.ply", out / "link_file.ply")
    with pytest.raises(ExportPathError, match="outside the output folder"):
        resolve_export_target(out, "link_dir/map.ply")
    with pytest.raises(ExportPathError, match="outside the output folder"):
        resolve_export_target(out, "link_file.ply")
    # A link that stays inside is fine.
    (out / "real").mkdir()
    os.symlink(out / "real", out / "inner")
    assert resolve_export_target(out, "inner/m.ply") == ((out / "real").resolve(), "m")


def test_a_file_in_the_way_is_refused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "afile").write_text("x")
    with pytest.raises(ExportPathError, match="not a folder"):
        resolve_export_target(out, "afile/m.ply")


def test_check_inside(tmp_path):
    check_inside(tmp_path, [tmp_path / "a.ply", tmp_path / "b" / "c.ply"])
    with pytest.raises(ExportPathError, match="outside"):
        check_inside(tmp_path / "sub", [tmp_path / "a.ply"])
