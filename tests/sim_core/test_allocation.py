"""Thrust allocation (``sim_core.engines._allocation``) and the thrusters a vehicle file
describes (``sim_core.thrusters``): ``lsq`` against SciPy's bounded least squares, its
tie-break by the optimality conditions, ``scale`` keeping the wrench's direction, and the
file's bad input refused by name."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from scipy.optimize import lsq_linear

from sim_core.engines._allocation import allocate_many
from sim_core.errors import ParameterFileError
from sim_core.thrusters import Thrusters, thrusters_from_list
from sim_core.vehicle import load_params, params_from_toml, vehicle_toml

ROOT = Path(__file__).resolve().parents[2]

#: The BlueROV2 Heavy's eight T200s (positions solved from the OsloMet matrix's arms).
HEAVY: list[dict[str, Any]] = [
    {"name": f"T{i + 1}", "position": p, "direction": d, "thrust": [-40.2, 51.5]}
    for i, (p, d) in enumerate(
        [
            ([0.156, 0.111, 0.085], [0.707, -0.707, 0.0]),
            ([0.156, -0.111, 0.085], [0.707, 0.707, 0.0]),
            ([-0.156, 0.111, 0.085], [-0.707, -0.707, 0.0]),
            ([-0.156, -0.111, 0.085], [-0.707, 0.707, 0.0]),
            ([0.12, 0.218, 0.0], [0.0, 0.0, -1.0]),
            ([0.12, -0.218, 0.0], [0.0, 0.0, 1.0]),
            ([-0.12, 0.218, 0.0], [0.0, 0.0, 1.0]),
            ([-0.12, -0.218, 0.0], [0.0, 0.0, -1.0]),
        ]
    )
]


def _random_set(seed: int, n: int) -> Thrusters:
    """n thrusters at random places and directions with random, asymmetric limits (a vehicle
    no issue names), redrawn until they produce every axis."""
    rng = np.random.default_rng(seed)
    while True:
        units = []
        for i in range(n):
            d = rng.normal(size=3)
            units.append({
                "name": f"R{i}",
                "position": list(rng.uniform(-0.4, 0.4, 3)),
                "direction": list(d / np.linalg.norm(d)),
                "thrust": [-float(rng.uniform(10, 60)), float(rng.uniform(10, 80))],
            })  # fmt: skip
        try:
            return thrusters_from_list(units, f"random-{seed}")
        except ParameterFileError:
            continue


SETS = {
    "heavy": thrusters_from_list(HEAVY, "heavy"),
    "random-10": _random_set(7, 10),
    # Eight and seven thrusters: the redundancy of two and one dimensions that stage 2
    # solves directly (``_least_thrust_small``), on a vehicle other than the Heavy.
    "random-8": _random_set(13, 8),
    "random-7": _random_set(17, 7),
    "random-6": _random_set(11, 6),
}


def _wrenches(t: Thrusters, n: int, seed: int) -> np.ndarray:
    """n wrenches from well inside to well beyond what ``t`` can give (each axis up to twice
    its capacity)."""
    rng = np.random.default_rng(seed)
    cap = np.asarray(t.capacity())
    out: np.ndarray = rng.normal(size=(n, 6)) * cap * rng.uniform(0.0, 2.0, size=(n, 1))
    return out


@pytest.mark.parametrize("name", sorted(SETS))
def test_lsq_comes_as_close_as_scipy_and_never_worse_than_scale(name: str) -> None:
    t = SETS[name]
    B, lo, hi = t.matrix, t.lower, t.upper
    taus = _wrenches(t, 10_000, seed=len(name))
    f_lsq = allocate_many(taus, B, lo, hi, True)
    f_scale = allocate_many(taus, B, lo, hi, False)
    assert np.all(f_lsq <= hi + 1e-12) and np.all(f_lsq >= lo - 1e-12)
    assert np.all(f_scale <= hi + 1e-12) and np.all(f_scale >= lo - 1e-12)
    err_lsq = np.linalg.norm(f_lsq @ B.T - taus, axis=1)
    err_scale = np.linalg.norm(f_scale @ B.T - taus, axis=1)
    err_scipy = np.array([
        np.linalg.norm(B @ lsq_linear(B, tau, bounds=(lo, hi), method="bvls", tol=1e-14).x - tau)
        for tau in taus
    ])  # fmt: skip
    assert np.abs(err_lsq - err_scipy).max() < 1e-9
    assert np.all(err_lsq <= err_scale + 1e-9)
    # Started from the last wrench's thrusts (as in flight), the same unique answer.
    f_warm = allocate_many(taus, B, lo, hi, True, True)
    assert np.abs(f_warm - f_lsq).max() < 1e-7
    # Not a vacuous check: a good share of the wrenches is beyond the thrusters, and there
    # lsq delivers strictly more than scale on many.
    assert (err_scipy > 1e-6).mean() > 0.3
    assert (err_lsq < err_scale - 1e-6).mean() > 0.1


def _kkt_residual(B: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """How far ``f`` is from the optimality conditions of least sum of squares among the
    thrusts within the bounds that give the wrench ``B f``: the smallest
    ||f - B^T nu - mu_lo + mu_hi|| over nu and mu >= 0 on the bounds ``f`` is at."""
    n = B.shape[1]
    at_lo = np.flatnonzero(f <= lo + 1e-9)
    at_hi = np.flatnonzero(f >= hi - 1e-9)
    A = np.hstack([-B.T, -np.eye(n)[:, at_lo], np.eye(n)[:, at_hi]])
    lower = np.r_[np.full(6, -np.inf), np.zeros(len(at_lo) + len(at_hi))]
    r = lsq_linear(A, -f, bounds=(lower, np.inf), method="bvls", tol=1e-14)
    return float(np.linalg.norm(A @ r.x + f))


@pytest.mark.parametrize("name", ["heavy", "random-10", "random-8", "random-7"])
def test_the_tie_break_is_the_least_sum_of_squares(name: str) -> None:
    """Where thrusters are redundant many thrusts give the closest wrench; lsq returns the
    one of least sum of squares: the optimality conditions hold (a certificate, for a convex
    problem), and a different closest-wrench thrust vector has a larger sum."""
    t = SETS[name]
    B, lo, hi = t.matrix, t.lower, t.upper
    taus = _wrenches(t, 400, seed=3)
    fs = allocate_many(taus, B, lo, hi, True)
    assert max(_kkt_residual(B, f, lo, hi) for f in fs) < 1e-9
    # SciPy's solver's closest-wrench thrusts are never of a smaller sum of squares.
    for tau, f in zip(taus, fs, strict=True):
        other = lsq_linear(B, tau, bounds=(lo, hi), method="bvls", tol=1e-14).x
        assert np.sum(other**2) >= np.sum(f**2) - 1e-7
    # The choice is real: other thrusts within the limits give the same wrench (a step in
    # the matrix's null space), each of a larger sum of squares.
    null = np.linalg.svd(B)[2][6:].T
    rng = np.random.default_rng(4)
    moved = 0
    for f in fs:
        g = f + null @ rng.normal(size=null.shape[1]) * 0.5
        if np.all(g <= hi) and np.all(g >= lo):
            moved += 1
            assert np.abs(B @ g - B @ f).max() < 1e-9
            assert np.sum(g**2) > np.sum(f**2)
    assert moved > 50


@pytest.mark.parametrize("name", sorted(SETS))
def test_a_wrench_the_thrusters_can_give_is_delivered_exactly(name: str) -> None:
    t = SETS[name]
    B, lo, hi = t.matrix, t.lower, t.upper
    rng = np.random.default_rng(5)
    # Any thrusts within the limits: their wrench is attainable, and lsq delivers it.
    taus = rng.uniform(lo, hi, size=(2000, len(lo))) @ B.T
    f = allocate_many(taus, B, lo, hi, True)
    assert np.abs(f @ B.T - taus).max() < 1e-9
    # scale delivers whole exactly the wrenches whose pseudo-inverse mix is within the limits
    # (with more than six thrusters a smaller set than the attainable one; with six, B is
    # square and the same set); both then give the same thrusts.
    mix = taus @ np.linalg.pinv(B).T
    inside = np.all((mix <= hi + 1e-9) & (mix >= lo - 1e-9), axis=1)
    if B.shape[1] > 6:
        assert 0 < inside.sum() < len(taus)
    else:
        assert inside.all()
    fs = allocate_many(taus[inside], B, lo, hi, False)
    assert np.abs(fs @ B.T - taus[inside]).max() < 1e-9
    assert np.abs(fs - f[inside]).max() < 1e-9


@pytest.mark.parametrize("name", sorted(SETS))
def test_scale_keeps_the_wrenchs_direction(name: str) -> None:
    t = SETS[name]
    B, lo, hi = t.matrix, t.lower, t.upper
    taus = _wrenches(t, 2000, seed=9)
    got = allocate_many(taus, B, lo, hi, False) @ B.T
    ratio = np.linalg.norm(got, axis=1) / np.linalg.norm(taus, axis=1)
    cos = np.sum(got * taus, axis=1) / np.linalg.norm(got, axis=1) / np.linalg.norm(taus, axis=1)
    assert np.all(1.0 - cos < 1e-12)
    assert np.all(ratio <= 1.0 + 1e-12) and (ratio < 0.999).mean() > 0.3


def test_the_heavys_thrusters_give_its_matrix_and_capacity() -> None:
    t = SETS["heavy"]
    # The OsloMet BlueROV2 Heavy configuration matrix (its 0.707 is 1/sqrt(2) rounded).
    oslomet = np.array([
        [0.707, 0.707, -0.707, -0.707, 0, 0, 0, 0],
        [-0.707, 0.707, -0.707, 0.707, 0, 0, 0, 0],
        [0, 0, 0, 0, -1, 1, 1, -1],
        [0.06, -0.06, 0.06, -0.06, -0.218, -0.218, 0.218, 0.218],
        [0.06, 0.06, -0.06, -0.06, 0.120, -0.120, 0.120, -0.120],
        [-0.1888, 0.1888, 0.1888, -0.1888, 0, 0, 0, 0],
    ])  # fmt: skip
    assert np.abs(t.matrix - oslomet).max() < 1e-3
    # Pure surge: two thrusters forward and two reverse along 45 deg, the reverse limit
    # smaller: 2 cos45 (51.5 + 40.2) = 129.7 N, three times the box's 37.9 N.
    assert t.capacity()[0] == pytest.approx(2 * np.sqrt(0.5) * (51.5 + 40.2), rel=1e-6)
    assert t.capacity()[2] == pytest.approx(2 * (51.5 + 40.2), rel=1e-6)


def _file(units: list[dict[str, Any]], **extra: Any) -> str:
    doc: dict[str, Any] = {"base": "bluerov2-heavy-box", "name": "t", "thrusters": {"unit": units}}
    doc["thrusters"].update(extra)
    return tomli_w.dumps(doc)


def test_a_vehicle_file_with_thrusters_round_trips() -> None:
    units = [dict(u, time_constant=0.1, dead_band=0.5) for u in HEAVY]
    units[0]["rate_limit"] = 400.0
    units[1]["curve"] = [[-1.0, -40.2], [-0.1, 0.0], [0.1, 0.0], [1.0, 51.5]]
    p = params_from_toml(_file(units))
    assert p.thrusters is not None and p.thrusters.names[0] == "T1"
    assert p.tau_max == p.thrusters.capacity()
    again = params_from_toml(vehicle_toml(p))
    assert again.thrusters == p.thrusters and again.tau_max == p.tau_max
    # A file's thrusters replace its base's box whole, and a box its base's thrusters.
    assert load_params("bluerov2-heavy-box").thrusters is None
    assert load_params("bluerov2-heavy-box").tau_max == (37.9, 37.9, 53.6, 11.7, 6.4, 10.1)
    heavy = load_params("bluerov2-heavy")
    assert heavy.thrusters is not None and heavy.tau_max == heavy.thrusters.capacity()


def _bad(units: list[dict[str, Any]], **extra: Any) -> str:
    with pytest.raises(ParameterFileError) as e:
        params_from_toml(_file(units, **extra), "v.toml")
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def _with(i: int, **change: Any) -> list[dict[str, Any]]:
    units = [dict(u) for u in HEAVY]
    units[i].update(change)
    return units


def test_bad_thrusters_are_refused_naming_the_thruster_and_field() -> None:
    assert "thruster 'T3': direction must be a unit vector, its length is 0.5" in _bad(
        _with(2, direction=[0.5, 0.0, 0.0])
    )
    assert "thruster 'T1': direction must be a unit vector, its length is 0" in _bad(
        _with(0, direction=[0.0, 0.0, 0.0])
    )
    assert "thruster 'T2': thrust must be [reverse, forward] with reverse < 0 < forward" in _bad(
        _with(1, thrust=[51.5, -40.2])
    )
    assert "thruster 'T5': time_constant must be between 0 and 10 s, got -0.1" in _bad(
        _with(4, time_constant=-0.1)
    )
    assert "thruster 'T1': dead_band must be" in _bad(_with(0, dead_band=45.0))
    assert "thruster 'T1': rate_limit must be positive" in _bad(_with(0, rate_limit=0.0))
    assert "thruster 'T1': unknown entry 'lag'" in _bad(_with(0, lag=0.1))
    assert "thruster 'T1': position must be a list of 3 finite numbers" in _bad(
        _with(0, position=[0.1, 0.2])
    )
    assert "curve's commands must increase from -1 to 1" in _bad(
        _with(0, curve=[[-1.0, -40.2], [0.5, 0.0], [0.2, 1.0], [1.0, 51.5]])
    )
    assert "curve's ends (-30, 51.5 N) must be the thrust limits" in _bad(
        _with(0, curve=[[-1.0, -30.0], [1.0, 51.5]])
    )
    assert "two thrusters are named 'T1'" in _bad(_with(1, name="T1"))
    assert "thrusters.tau_max with thrusters.unit" in _bad(HEAVY, tau_max=[1.0] * 6)
    # The four horizontal thrusters alone: no heave, roll or pitch, and no pure surge or
    # sway either (below the centre of gravity, they roll and pitch the vehicle as they push).
    assert "cannot produce X, Y, Z, K, M in both directions" in _bad(HEAVY[:4])
    # Eight vertical thrusters: no surge, sway or yaw.
    vertical = [dict(u, direction=[0.0, 0.0, 1.0]) for u in HEAVY]
    assert "cannot produce X, Y, N in both directions" in _bad(vertical)


def test_the_cli_refuses_a_bad_thruster_in_one_line(tmp_path: Path) -> None:
    from sdre_tune.cli import main

    path = tmp_path / "v.toml"
    path.write_text(_file(_with(2, direction=[0.5, 0.0, 0.0])))
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["vehicle", "check", str(path)])
    assert code != 0
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and "thruster 'T3': direction must be a unit vector" in lines[0]


def test_the_deliverable_box_is_the_largest_the_thrusters_always_give() -> None:
    """Every corner of the deliverable box is a wrench the thrusters give exactly (SciPy's
    bounded least squares finds no residual); 1 % more and some corner is not."""
    t = load_params("bluerov2-heavy").thrusters
    assert t is not None
    d, cap = np.array(t.deliverable()), np.array(t.capacity())
    assert np.allclose(d / cap, d[0] / cap[0]) and 0.3 < d[0] / cap[0] < 0.4
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=6)))

    def worst(box: np.ndarray) -> float:
        return max(
            float(np.linalg.norm(t.matrix @ lsq_linear(t.matrix, c * box, (t.lower, t.upper),
                                                         tol=1e-12).x - c * box))
            for c in corners
        )  # fmt: skip

    assert worst(d) < 1e-6
    assert worst(1.01 * d) > 1e-3
    # The box file's hand-derived limits are inside it (a third of each group's reach with
    # the smaller, reverse, thrust).
    assert np.all(np.array(load_params("bluerov2-heavy-box").tau_max) <= d)


def _after_stage_one(t: Thrusters, tau: np.ndarray) -> tuple[Any, ...]:
    """``lsq_mix``'s first stage from the clipped mix, in plain Python: the thrusts, their
    bounds' status, the tolerance and the scratch the second stage takes."""
    from sim_core.engines import _allocation as al

    B, lo, hi = t.matrix, t.lower, t.upper
    pinv = np.linalg.pinv(B)
    mix = pinv @ tau
    f = np.clip(mix, lo, hi)
    status = np.where(mix >= hi, 1, np.where(mix <= lo, -1, 0)).astype(np.int64)
    tol = 1e-12 * max(hi.max(), -lo.min())
    n = len(lo)
    idx, vec, work = np.zeros(n, dtype=np.int64), np.empty(3 * n + 18), np.empty(al._WORK)
    al._closest(B, tau, lo, hi, f, status, tol, idx, vec, work)
    return B, pinv, lo, hi, f, status, tol, idx, vec, work


@pytest.mark.parametrize("name", ["heavy", "random-8", "random-7", "random-10"])
def test_the_direct_second_stage_is_the_active_sets_answer(name: str) -> None:
    """Where the thrusters' redundancy has one or two dimensions, the second stage is solved
    in the null space directly; from the same first-stage thrusts it gives the active set's
    thrusts. With more (four on random-10) it declines and the active set runs."""
    from sim_core.engines import _allocation as al

    t = SETS[name]
    taus = _wrenches(t, 300, seed=21)
    taken = 0
    for tau in taus:
        B, pinv, lo, hi, f, status, tol, idx, vec, work = _after_stage_one(t, tau)
        if np.all((pinv @ tau <= hi) & (pinv @ tau >= lo)):
            continue  # the mix is the answer: lsq_mix never reaches the stages
        direct = f.copy()
        ok = al._least_thrust_small(B, pinv, lo, hi, direct, float(tol), np.empty(al._WORK))
        active = f.copy()
        al._least_thrust(B, lo, hi, active, status.copy(), float(tol), idx, vec, work)
        if name == "random-10":
            assert not ok and np.array_equal(direct, f)
            continue
        assert ok
        taken += 1
        assert np.abs(direct - active).max() < 1e-8
        assert np.abs(B @ direct - B @ f).max() < 1e-9
    assert name == "random-10" or taken > 100
