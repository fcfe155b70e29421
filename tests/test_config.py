"""The TOML configuration file."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from introspect.config import load_config
from introspect.errors import ConfigError
from introspect.labels import NAVIGATION_LABELS


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "cfg.toml"
    path.write_text(text)
    return path


def test_defaults_are_the_navigation_task() -> None:
    config = load_config(None)
    assert config.label_set == NAVIGATION_LABELS
    assert config.feature_spec is None
    assert config.model == {}


def test_full_config(tmp_path: Path) -> None:
    config = load_config(
        write(
            tmp_path,
            """
[labels]
names = ["approach", "grasp", "lift"]
start = ["approach"]
end = ["lift"]
[features]
window = 4
[[features.field]]
name = "m"
agg = "mean"
columns = ["force"]
[model]
map_dim = 12
kappa = 1
[logs]
rate_hz = 10
""",
        )
    )
    assert config.label_set.all == ("approach", "grasp", "lift", "nomark")
    assert config.feature_spec is not None
    assert config.feature_spec.window == 4
    assert config.model == {"map_dim": 12, "kappa": 1}
    assert config.rate_hz == 10.0


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[modle]\nx = 1\n", "unknown sections ['modle']"),
        ("[model]\nmapdim = 3\n", "unknown [model] keys ['mapdim']"),
        ("[model]\nmap_dim = 'big'\n", "[model] map_dim has the wrong type: 'big'"),
        ("[model]\nsplit = 1\n", "[model] split has the wrong type: 1"),
        ("[labels]\nnames = ['a']\nstart = ['b']\n", "labels.start names ['b']"),
        ("[labels]\nnames = ['a', 'nomark']\n", "'nomark' is implicit"),
        ("[logs]\nrate_hz = -1\n", "rate_hz must be a positive number"),
        ("model = [", "cannot read the configuration"),
    ],
)
def test_bad_configs(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_config(write(tmp_path, text))


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "nope.toml")


def test_configuration_doc_lists_every_model_key_with_its_default() -> None:
    import inspect
    import re
    from pathlib import Path

    from introspect.config import MODEL_KEYS
    from introspect.model import MAP_UPDATES_PER_CELL, BehaviourModel

    doc = (Path(__file__).parents[1] / "docs" / "configuration.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| ([^|]+) \|", doc, flags=re.MULTILINE))
    assert set(rows) == set(MODEL_KEYS)
    defaults = inspect.signature(BehaviourModel).parameters
    for key, shown in rows.items():
        value = defaults[key].default
        shown = shown.strip()
        if key == "map_updates":
            assert value is None
            assert shown == f"{MAP_UPDATES_PER_CELL} per cell"
        elif key == "min_angle":
            assert value is None
            assert shown == "auto"
        elif value is None or key == "feature_spec":
            assert shown == "–", key
        elif isinstance(value, bool):
            assert shown == str(value).lower(), key
        elif isinstance(value, str):
            assert shown == f'`"{value}"`', key
        else:
            assert float(shown) == value, key
