from dataclasses import dataclass, field
from typing import Literal

import pytest

from gs4.config import dump_config, load_config, parse_overrides, with_overrides
from gs4.errors import ConfigError


@dataclass
class Inner:
    iters: int = 3
    mode: Literal["fast", "slow"] = "fast"


@dataclass
class Outer:
    name: str = "x"
    lr: float = 0.1
    inner: Inner = field(default_factory=Inner)
    sizes: tuple[int, ...] = (1, 2)


def test_inheritance_merges_nested_keys(tmp_path):
    (tmp_path / "base.yaml").write_text("name: base\nlr: 0.5\ninner:\n  iters: 7\n  mode: slow\n")
    (tmp_path / "child.yaml").write_text("base: base.yaml\ninner:\n  iters: 9\n")
    cfg = load_config(tmp_path / "child.yaml", Outer)
    assert cfg == Outer(name="base", lr=0.5, inner=Inner(iters=9, mode="slow"))


def test_unknown_key_names_key_and_file(tmp_path):
    (tmp_path / "base.yaml").write_text("inner:\n  iterz: 7\n")
    (tmp_path / "child.yaml").write_text("base: base.yaml\n")
    with pytest.raises(ConfigError, match=r"base\.yaml.*unknown key 'inner\.iterz'"):
        load_config(tmp_path / "child.yaml", Outer)


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("lr: fast\n", "key 'lr'.*expected a number"),
        ("inner:\n  mode: medium\n", "key 'inner.mode'.*allowed values"),
        ("inner:\n  iters: 2.5\n", "key 'inner.iters'.*expected an integer"),
        ("sizes: 3\n", "key 'sizes'.*expected a list"),
        ("- 1\n", "mapping at the top level"),
    ],
)
def test_wrong_types_are_errors(tmp_path, text, pattern):
    (tmp_path / "c.yaml").write_text(text)
    with pytest.raises(ConfigError, match=pattern):
        load_config(tmp_path / "c.yaml", Outer)


def test_exponent_without_a_dot_is_a_number(tmp_path):
    """PyYAML reads 5e-3 as a string; a float key takes it as the number it means."""
    (tmp_path / "c.yaml").write_text("lr: 5e-3\n")
    assert load_config(tmp_path / "c.yaml", Outer).lr == 0.005
    assert with_overrides(Outer(), {"lr": "-2E+1"}).lr == -20.0
    with pytest.raises(ConfigError, match="key 'lr'.*expected a number"):
        with_overrides(Outer(), {"lr": "5e"})


def test_circular_base_and_missing_base(tmp_path):
    (tmp_path / "a.yaml").write_text("base: b.yaml\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\n")
    with pytest.raises(ConfigError, match="circular"):
        load_config(tmp_path / "a.yaml", Outer)
    (tmp_path / "c.yaml").write_text("base: nowhere.yaml\n")
    with pytest.raises(ConfigError, match="nowhere.yaml not found"):
        load_config(tmp_path / "c.yaml", Outer)


def test_dump_and_reload_round_trip_and_overrides(tmp_path):
    cfg = with_overrides(Outer(), {"inner.iters": 5, "name": "y"})
    dump_config(cfg, tmp_path / "resolved.yaml")
    assert load_config(tmp_path / "resolved.yaml", Outer) == cfg
    with pytest.raises(ConfigError, match="unknown key 'inner.nope'"):
        with_overrides(cfg, {"inner.nope": 1})


def test_every_shipped_system_config_loads():
    """Each static_configs/*.yaml that is not a training config is a valid system config."""
    from pathlib import Path

    from gs4.slam.config import load_system_config
    from gs4.slam.tracking import make_tracker

    configs = sorted(p for p in (Path(__file__).resolve().parents[1] / "static_configs").glob("*.yaml") if not p.name.startswith("train_"))
    assert len(configs) >= 4 and "base.yaml" in [p.name for p in configs], configs
    for path in configs:
        cfg = load_system_config(path)
        make_tracker(cfg.tracker).close()  # the tracker validates its own settings


def test_parse_overrides_reads_yaml_values_in_order():
    got = parse_overrides(["inner.iters=9", "lr=5e-3", "name= spaced ", "sizes=[3, 4]", "inner.mode=slow", "inner.iters=11"])
    assert got == {"inner.iters": 11, "lr": "5e-3", "name": "spaced", "sizes": [3, 4], "inner.mode": "slow"}
    cfg = with_overrides(Outer(), got)
    assert (cfg.inner.iters, cfg.lr, cfg.sizes, cfg.inner.mode) == (11, 0.005, (3, 4), "slow")
    assert parse_overrides([]) == {} and parse_overrides(["a=b=c"]) == {"a": "b=c"}
    for bad in ("lr", "=3", " =3"):
        with pytest.raises(ConfigError, match="--set .*expected KEY=VALUE"):
            parse_overrides([bad])
    with pytest.raises(ConfigError, match="--set 'lr=\\[1': the value is not valid YAML"):
        parse_overrides(["lr=[1"])
