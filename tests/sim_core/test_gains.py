"""Diagonal weights and the gains YAML format."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_core import PAPER_GAINS, Gains, GainsError, dump_gains, load_gains


def test_round_trip_with_extra_keys(tmp_path: Path) -> None:
    g = PAPER_GAINS["spiral"]
    f = tmp_path / "g.yaml"
    f.write_text(dump_gains(g, {"study": "s1", "metrics": {"x": 0.01}}))
    assert load_gains(f) == g
    assert "study: s1" in f.read_text()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("Q: [1, 2\nR: [", "malformed YAML"),
        ("- 1\n- 2\n", "expected a mapping"),
        ("R: [1, 1, 1, 1, 1, 1]\n", "missing key Q"),
        ("Q: [1, 1, 1]\nR: [1, 1, 1, 1, 1, 1]\n", "12 diagonal entries, got 3"),
        ("Q: [1,1,1,1,1,1,1,1,1,1,1,1]\nR: [1, 1]\n", "6 diagonal entries, got 2"),
        ("Q: [0,1,1,1,1,1,1,1,1,1,1,1]\nR: [1,1,1,1,1,1]\n", r"Q\[0\] must be positive"),
        ("Q: [1,1,1,1,1,1,1,1,1,1,1,1]\nR: [1,1,1,-2,1,1]\n", r"R\[3\] must be positive"),
        ("Q: [1,1,1,1,1,.nan,1,1,1,1,1,1]\nR: [1,1,1,1,1,1]\n", r"Q\[5\] must be finite"),
        ("Q: [1,1,1,1,1,1,1,1,1,1,1,.inf]\nR: [1,1,1,1,1,1]\n", r"Q\[11\] must be finite"),
        ("Q: [1,1,1,1,1,1,1,1,1,1,1,x]\nR: [1,1,1,1,1,1]\n", r"Q\[11\] is not a number"),
        ("Q: 5\nR: [1,1,1,1,1,1]\n", "must be a list"),
    ],
)
def test_bad_gains_files(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "g.yaml"
    f.write_text(text)
    with pytest.raises(GainsError, match=message):
        load_gains(f)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(GainsError, match="no such gains file"):
        load_gains(tmp_path / "nope.yaml")


def test_gains_validate_in_code() -> None:
    with pytest.raises(GainsError, match="positive"):
        Gains((1.0,) * 11 + (-1.0,), (1.0,) * 6)
    with pytest.raises(GainsError, match="not a number"):
        Gains((True,) * 12, (1.0,) * 6)  # type: ignore[arg-type]
