"""Where a study starts: the trials enqueued after its baseline, from what is already known.

A study's trial 0 is its baseline (the paper's or Bryson's gains, ``tuner.study``). After it
come, when the study's budget has room:

- the **known good** point: the baseline's gains with every parameter group that declares a
  recommended point at it (``tuner.candidate.Group.recommend``; the command group's: the
  model's feedforward at 1 and the lead at the thrusters' lag). One trial, so the law's known
  good corner is always tried, whatever the sampler;
- a **warm start** (``StudySpec.warm_start = "STUDY[:N]"``): the N best candidates of another
  study on the same storage, carried into this study's space. Another scenario, mission or
  vehicle is allowed. The weights are carried relative to each study's baseline (w = w_base *
  w_source / w_source_base, entry by entry): when both baselines are Bryson's rule on their
  vehicles this is Bryson-normalized weights (an error as large against each vehicle's
  tolerances, a command as large against each vehicle's full scale); on the same vehicle and
  baseline the weights are carried as they are. A group's settings (a filter's noise, a lead
  in seconds, a feedforward share) are physical and carried as they are; a group the source
  did not tune starts at its default. A candidate the space cannot hold (a parameter outside
  its bounds) is refused by name, not clipped: the point of a warm start is the point.

Every start is one enqueued trial with the user attribute ``tuner.storage.START`` saying
where it came from; the carried set is stored with the study (``tuner.storage.STUDY_WARM_START``,
the source's best up to ``PRIOR``) so that a process resuming it never reads the source
again, and CMA-ES takes it as its prior (``source_trials``, Optuna's warm-starting CMA-ES:
Nomura et al., AAAI 2021). TPE and the other samplers learn from the enqueued trials.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import optuna
from optuna.distributions import BaseDistribution
from optuna.trial import FrozenTrial

from sim_core import Gains
from tuner import storage as st
from tuner.space import SearchSpace

if TYPE_CHECKING:
    from tuner.study import Prepared

#: How many warm-start trials a study may enqueue (``STUDY[:N]``), and the default N.
MAX_WARM = 1000
DEFAULT_WARM = 10
#: How many of the source's best candidates are kept as CMA-ES's prior (it fits its start
#: to the best tenth of them: ``cmaes.get_warm_start_mgd``'s gamma = 0.1).
PRIOR = 100
#: How the carried weights relate to the source's (shown with the study and its export).
CARRIED = (
    "weights relative to each study's baseline (Bryson-normalized when both baselines are "
    "Bryson's rule); group settings as they are"
)
_WARM = re.compile(r"^(?P<study>[A-Za-z0-9][A-Za-z0-9._-]{0,99})(?::(?P<n>[0-9]{1,9}))?$")


class StartError(ValueError):
    """A warm start cannot be made as asked; the message says why in one line."""


def parse_warm(text: str) -> tuple[str, int | None]:
    """``STUDY[:N]`` as (study, N); N is None when not given (``DEFAULT_WARM``, or fewer if
    the budget has less room).

    Raises
    ------
    StartError
        Not of that form, or N outside 1 .. ``MAX_WARM``.
    """
    m = _WARM.match(text.strip()) if isinstance(text, str) else None
    if m is None:
        raise StartError(
            f"warm start {text!r}: expected STUDY or STUDY:N (a study's name, N its best trials)"
        )
    n = int(m["n"]) if m["n"] is not None else None
    if n is not None and not 1 <= n <= MAX_WARM:
        raise StartError(f"warm start {text!r}: N must be between 1 and {MAX_WARM}, got {n}")
    return m["study"], n


def known_good(prepared: Prepared) -> tuple[dict[str, float], list[str]] | None:
    """The known good start's parameters and the groups that set it, or None when no group
    of the study declares a point (or the point is the baseline itself)."""
    scenario = prepared.scenarios[0]
    space = prepared.space
    points = {g.name: g.recommended(scenario) for g in space.groups}
    named = [name for name, p in points.items() if p is not None]
    if not named:
        return None
    groups = {
        g.name: points[g.name] or g.defaults()  # a group without a point keeps its defaults
        for g in space.groups
    }
    params = space.params_for(scenario.paper_gains, groups)
    if params == space.params_for(scenario.paper_gains):
        return None
    return params, named


@dataclass(frozen=True)
class WarmStart:
    """The candidates carried from a source study: the best first, ``n`` of them enqueued,
    all of them (up to ``PRIOR``) CMA-ES's prior."""

    source: str
    n: int
    #: (source trial number, its value, this study's parameters), best first.
    trials: tuple[tuple[int, float, dict[str, float]], ...]

    def to_json(self) -> dict[str, Any]:
        """What the study stores (``tuner.storage.STUDY_WARM_START``)."""
        return {
            "source": self.source,
            "n": self.n,
            "carried": CARRIED,
            "trials": [{"trial": k, "value": v, "params": p} for k, v, p in self.trials],
        }

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> WarmStart:
        """Read back what ``to_json`` stored."""
        trials = tuple(
            (int(t["trial"]), float(t["value"]), {k: float(x) for k, x in t["params"].items()})
            for t in doc["trials"]
        )
        return cls(str(doc["source"]), int(doc["n"]), trials)

    def prior(self, space: SearchSpace) -> list[FrozenTrial]:
        """The carried candidates as complete trials of ``space``: CMA-ES's ``source_trials``."""
        dists: dict[str, BaseDistribution] = dict(space.distributions)
        return [
            optuna.trial.create_trial(params=p, distributions=dists, value=v)
            for _, v, p in self.trials
        ]


def _ratio_carry(source_base: Gains, target_base: Gains, gains: Gains) -> Gains:
    src = (*source_base.q, *source_base.r)
    tgt = (*target_base.q, *target_base.r)
    w = (*gains.q, *gains.r)
    out = [t * (x / s) for s, t, x in zip(src, tgt, w, strict=True)]
    return Gains(tuple(out[:12]), tuple(out[12:]))


def _outside(space: SearchSpace, params: Mapping[str, float]) -> list[str]:
    """The parameters whose carried value lies outside the space's bounds (a relative
    1e-9 of slack for the round trip through the weights' ratio)."""
    out = []
    for p in space.parameters:
        v = params[p.name]
        slack = 1e-9 * max(abs(p.low), abs(p.high))
        if not p.low - slack <= v <= p.high + slack:
            out.append(p.name)
    return out


def _source_trials(source: optuna.Study) -> list[FrozenTrial]:
    """The source's candidates that ran (not failed), best first (ties: earlier first).
    A two-objective source is ranked on its first objective (the tracking error)."""
    ran = st.completed_candidates(source)
    return sorted(ran, key=lambda t: (t.values[0], t.number))


def carry(
    source: optuna.Study,
    source_base: Gains,
    text: str,
    prepared: Prepared,
    room: int,
) -> WarmStart:
    """The warm start ``text`` (``STUDY[:N]``) of a study resolved to ``prepared``, from the
    study ``source`` (its baseline's gains ``source_base``); ``room`` is how many trials the
    budget leaves after the other starts.

    Raises
    ------
    StartError
        N beyond the budget's room, nothing that ran in the source, or best candidates
        outside this study's space (named).
    """
    name, asked = parse_warm(text)
    n = min(DEFAULT_WARM, room) if asked is None else asked
    if not 1 <= n <= room:
        raise StartError(
            f"warm start {text!r}: N = {n}, but the budget has room for {room} warm-start "
            "trials after the baseline (and the known good start)"
        )
    ranked = _source_trials(source)
    if not ranked:
        raise StartError(f"warm start: study {name!r} has no candidate that ran yet")
    space = prepared.space
    base = prepared.scenarios[0].paper_gains
    kept: list[tuple[int, float, dict[str, float]]] = []
    for i, t in enumerate(ranked[: max(n, PRIOR)]):
        cand = st.trial_candidate(t)
        gains = _ratio_carry(source_base, base, cand.gains)
        params = space.params_for(gains, dict(cand.groups), clip=False)
        bad = _outside(space, params)
        if bad and i < n:
            raise StartError(
                f"warm start from {name!r}: its trial {t.number} does not fit this study's "
                f"space: {', '.join(bad)} outside their bounds (widen space.bounds or "
                "space.factor, or take fewer trials)"
            )
        if not bad:
            kept.append((t.number, float(t.values[0]), params))
    return WarmStart(name, min(n, len(kept)), tuple(kept))


def enqueue(study: optuna.Study, prepared: Prepared, warm: WarmStart | None, n_trials: int) -> None:
    """Enqueue the starts that follow the baseline: the known good point, then the warm
    start's ``n`` best, as far as the budget of ``n_trials`` has room."""
    room = n_trials - 1
    good = known_good(prepared)
    if good is not None and room > 0:
        params, groups = good
        study.enqueue_trial(params, user_attrs={st.START: {"kind": "known-good", "groups": groups}})
        room -= 1
    if warm is None:
        return
    for k, _, params in warm.trials[: min(warm.n, room)]:
        study.enqueue_trial(
            params, user_attrs={st.START: {"kind": "warm", "study": warm.source, "trial": k}}
        )


def room_for_warm(prepared: Prepared, n_trials: int) -> int:
    """How many warm-start trials a budget of ``n_trials`` holds after the baseline and the
    known good start."""
    return n_trials - 1 - (known_good(prepared) is not None)
