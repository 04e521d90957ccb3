"""Export tuned gains, with provenance, in the formats their readers take.

``yaml`` (the default) is the gains file ``sdre-tune simulate --gains FILE`` reads: ``Q`` and
``R`` at the top, then one mapping per extra parameter group the study tuned
(``tuner.candidate``; e.g. ``lag: {tau: 0.12}``), and a ``provenance`` block (study, trial,
sampler, seed, scenarios, the study's loop settings, values, metrics, sdre-tune version,
time) that readers ignore.

``json`` is the same document as JSON, for any other consumer.

``ros2`` is a ROS 2 parameters file, the shape ``ros2 run ... --ros-args --params-file FILE``
and a launch file's ``parameters=[FILE]`` load into one node::

    sdre_controller:            # the node name (``--node``; DEFAULT_NODE)
      ros__parameters:
        Q: [...]                # 12 doubles, state order (Q_names)
        R: [...]                # 6 doubles, tau order (R_names)
        Q_names: [x, xdot, ...]
        R_names: [X, Y, Z, K, M, N]
        filter:                 # one mapping per tuned group: parameters filter.<entry>
          q_pos: 0.01
        provenance: '{"study": ...}'   # the provenance block as one JSON string

Every parameter has one ROS 2 type (double arrays, string arrays, doubles, a string), as
``rcl_yaml_param_parser`` requires. ``simulate --gains`` reads all three formats back
(``tuner.candidate.candidate_of``), to the same bits.
"""

from __future__ import annotations

import datetime as dt
import json
import re
from collections.abc import Mapping
from typing import Any

import optuna
import yaml
from optuna.trial import FrozenTrial

from sim_core import dump_gains
from sim_core.gains import Q_NAMES, R_NAMES
from tuner import storage as st
from tuner.candidate import Candidate
from tuner.missions import flown_vehicle_label, mission_label
from tuner.study import best_of, upgraded

try:
    from importlib.metadata import version

    VERSION = version("sdre-tune")
except Exception:  # a source tree that was never installed
    VERSION = "0+unknown"


def provenance(
    study: optuna.Study, trial: FrozenTrial, paper: FrozenTrial | None = None
) -> dict[str, Any]:
    """Where a trial's gains came from, as plain data. ``paper``: the study's paper trial, if
    the caller has it (else it is looked up among all the study's trials)."""
    if paper is None:
        paper = st.paper_trial(study.get_trials(deepcopy=False))
    raw = study.user_attrs.get(st.STUDY_SPEC)
    spec = upgraded(json.loads(raw)) if raw is not None else {}
    return provenance_of(study.study_name, spec, study.user_attrs, trial, paper)


def provenance_of(
    study_name: str,
    spec: dict[str, Any],
    attrs: Mapping[str, Any],
    trial: FrozenTrial,
    paper: FrozenTrial | None,
) -> dict[str, Any]:
    """``provenance`` from the study's name, spec and user attributes (its certifications),
    for a caller that has read them (the API: its stored spec, without loading the Optuna
    study)."""
    return {
        "study": study_name,
        "trial": trial.number,
        "sampler": spec.get("sampler"),
        "seed": spec.get("seed"),
        "scenarios": spec.get("scenarios"),
        # The loop the gains were tuned in (a solve period, a filter...): they are a set for it.
        "loop": {k: v for k, v in (spec.get("loop") or {}).items() if v is not None} or None,
        "vehicle": flown_vehicle_label(spec),
        "missions": [mission_label(m) for m in spec.get("missions") or []],
        "objective": spec.get("objective", {}).get("kind"),
        # A warm-started study names its source; a start trial says which it was.
        "warm_start": spec.get("warm_start"),
        "start": trial.user_attrs.get(st.START),
        "values": list(trial.values or []),
        "paper_values": list(paper.values) if paper is not None and paper.values else None,
        "metrics": trial.user_attrs.get(st.METRICS),
        "certification": attrs.get(st.certification_key(trial.number)),
        "sdre_tune_version": VERSION,
        "exported_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }


#: The export formats, and the media type and file suffix of each.
FORMATS: dict[str, tuple[str, str]] = {
    "yaml": ("application/yaml", ".yaml"),
    "ros2": ("application/yaml", ".ros2.yaml"),
    "json": ("application/json", ".json"),
}
#: The ROS 2 node a ``ros2`` export configures unless told another.
DEFAULT_NODE = "sdre_controller"
#: A ROS 2 node name (optionally namespaced: ``/ns/name``), or ``/**`` (every node).
_NODE = re.compile(r"^(/\*\*|/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)$")


class ExportError(ValueError):
    """An export format or node name is not one this module writes; one line says which."""


def check_format(fmt: str, node: str = DEFAULT_NODE) -> None:
    """Raise ExportError unless ``fmt`` is a format and ``node`` a ROS 2 node name."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if not _NODE.match(node):
        raise ExportError(
            f"{node!r} is not a ROS 2 node name (letters, digits and _, not starting with a "
            "digit; optionally /namespace/name, or /**)"
        )


def render(
    cand: Candidate, prov: Mapping[str, Any], fmt: str = "yaml", node: str = DEFAULT_NODE
) -> str:
    """The text of ``cand`` with its provenance in export format ``fmt`` (see the module).

    Examples
    --------
    >>> from sim_core import Gains
    >>> from tuner.candidate import Candidate
    >>> c = Candidate(Gains((1.0,) * 12, (2.0,) * 6), {})
    >>> text = render(c, {"study": "demo"}, "ros2", node="pilot")
    >>> print(text.splitlines()[1])
      ros__parameters:
    >>> params = yaml.safe_load(text)["pilot"]["ros__parameters"]
    >>> params["R"], params["R_names"], params["provenance"]
    ([2.0, 2.0, 2.0, 2.0, 2.0, 2.0], ['X', 'Y', 'Z', 'K', 'M', 'N'], '{"study": "demo"}')
    """
    check_format(fmt, node)
    groups = cand.groups_json()
    if fmt == "yaml":
        return dump_gains(cand.gains, {**groups, "provenance": dict(prov)})
    doc: dict[str, Any] = {**cand.gains.to_dict()}
    if fmt == "json":
        doc.update(groups)
        doc["provenance"] = dict(prov)
        # repr-exact floats (json writes the shortest round-tripping form), one key per line.
        return json.dumps(doc, indent=2, allow_nan=False) + "\n"
    doc.update({"Q_names": list(Q_NAMES), "R_names": list(R_NAMES)})
    doc.update(groups)
    doc["provenance"] = json.dumps(dict(prov), sort_keys=False, allow_nan=False)
    return yaml.dump(
        {node: {"ros__parameters": doc}},
        Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper),
        sort_keys=False,
        default_flow_style=None,
        width=1 << 16,
    )


def export_yaml(
    study: optuna.Study,
    trial: FrozenTrial | None = None,
    *,
    paper: FrozenTrial | None = None,
    fmt: str = "yaml",
    node: str = DEFAULT_NODE,
) -> str:
    """The gains file of ``trial`` (default: the best trial, single-objective studies) in
    export format ``fmt`` (``yaml``, ``ros2``, ``json``); ``paper`` as in ``provenance``.

    Raises
    ------
    ValueError
        No completed trial to export (or a multi-objective study without ``trial``); an
        unknown format or node name (ExportError).
    """
    check_format(fmt, node)
    if trial is None:
        if len(study.directions) > 1:
            raise ValueError("a multi-objective study has a Pareto front: name the trial")
        best = best_of(study)
        if not best:
            raise ValueError(f"study {study.study_name!r} has no completed trial yet")
        trial = best[0]
    return render(st.trial_candidate(trial), provenance(study, trial, paper), fmt, node)
