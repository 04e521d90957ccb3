"""``--format yaml|ros2|json``: a tuned candidate (gains, filter and command groups) exported
three ways through ``tune --export``, each read back by ``simulate --gains`` to the same
trajectory, bit for bit; the ROS 2 file's documented structure; bad format and node."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from sdre_tune import export_options
from tests.cli.conftest import assert_one_line_error, run_cli
from tuner import export

SCENARIO = ("--scenario", "station-nav", "--duration", "4")


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One 3-trial study (gains + filter + command), exported in each format."""
    d = tmp_path_factory.mktemp("fmt")
    common = (
        "tune",
        *SCENARIO,
        "--group",
        "filter",
        "--group",
        "command",
        "--trials",
        "3",
        "--seed",
        "5",
        "--storage",
        f"sqlite:///{d / 's.db'}",
        "--study",
        "fmt",
        "--no-progress",
    )
    files = {"yaml": d / "g.yaml", "ros2": d / "g.ros2.yaml", "json": d / "g.json"}
    for fmt, path in files.items():
        p = run_cli(*common, "--export", str(path), "--format", fmt, "--node", "/rov/sdre")
        assert p.returncode == 0, p.stderr
    return files


def test_ros2_file_has_the_documented_structure(exported: dict[str, Path]) -> None:
    plain = yaml.safe_load(exported["yaml"].read_text())
    doc = yaml.safe_load(exported["ros2"].read_text())
    assert list(doc) == ["/rov/sdre"] and list(doc["/rov/sdre"]) == ["ros__parameters"]
    params = doc["/rov/sdre"]["ros__parameters"]
    assert list(params) == ["Q", "R", "Q_names", "R_names", "filter", "command", "provenance"]
    assert params["Q"] == plain["Q"] and params["R"] == plain["R"]
    assert params["filter"] == plain["filter"] and params["command"] == plain["command"]
    assert set(params["filter"]) == {"q_lin", "q_ang", "r_scale"}
    # Every parameter has one ROS 2 type: double arrays, string arrays, doubles, a string.
    assert all(type(v) is float for v in params["Q"] + params["R"])
    assert all(type(v) is str for v in params["Q_names"] + params["R_names"])
    assert all(type(v) is float for g in ("filter", "command") for v in params[g].values())
    prov = json.loads(params["provenance"])
    assert prov["study"] == "fmt" and prov == {
        **plain["provenance"],
        "exported_at": prov["exported_at"],
    }
    js = json.loads(exported["json"].read_text())
    assert {k: v for k, v in js.items() if k != "provenance"} == {
        k: v for k, v in plain.items() if k != "provenance"
    }


def test_every_format_flies_the_same_run_bit_for_bit(
    exported: dict[str, Path], tmp_path: Path
) -> None:
    runs = {}
    for fmt, path in exported.items():
        out = tmp_path / f"{fmt}.csv"
        p = run_cli("simulate", *SCENARIO, "--gains", str(path), "--save", str(out), "--json")
        assert p.returncode == 0, p.stderr
        res = json.loads(p.stdout)
        assert res["loop"]["filter"] == yaml.safe_load(exported["yaml"].read_text())["filter"]
        runs[fmt] = out.read_bytes()
    assert runs["ros2"] == runs["yaml"] and runs["json"] == runs["yaml"]
    assert len(runs["yaml"]) > 1000


def test_the_light_options_agree_with_the_exporter() -> None:
    assert tuple(export.FORMATS) == export_options.FORMAT_NAMES
    assert export_options.DEFAULT_NODE == export.DEFAULT_NODE


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--format", "xml"), "'xml' is not one of 'yaml', 'ros2', 'json'"),
        (("--node", "9lives"), "is not a ROS 2 node name"),
        (("--node", "a b"), "is not a ROS 2 node name"),
    ],
)
def test_bad_format_or_node_is_one_line(args: tuple[str, ...], needle: str, tmp_path: Path) -> None:
    p = run_cli("tune", *SCENARIO, "--trials", "1", "--export", str(tmp_path / "x"), *args)
    assert_one_line_error(p, needle)
    assert not (tmp_path / "x").exists()
