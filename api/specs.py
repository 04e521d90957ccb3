"""The one reading of a study's stored spec in the service.

A study's spec is stored once for the service, in its row (``StudyRow.spec``, written by
``api.queue.submit`` from the spec validated at the request). Every reader in the service,
the workers, the reaper and the routes, turns it into a ``StudySpec`` here and nowhere else.
Optuna's copy (the study attribute ``tuner.storage.STUDY_SPEC``) is what ``sdre-tune tune``
resumes from and what a resume is compared with; the service does not read it.
"""

from __future__ import annotations

import functools
import json
from typing import Any

from tuner.study import StudySpec


def spec_of(stored: dict[str, Any]) -> StudySpec:
    """The ``StudySpec`` of a stored spec (read once per process: the same stored spec is
    parsed once and kept, so a worker or a page's polls do not re-validate it).

    Raises
    ------
    tuner.study.TunerError
        The stored spec no longer validates (a study from an older release whose settings
        were since removed).
    """
    return _parse(json.dumps(stored, sort_keys=True))


@functools.lru_cache(maxsize=64)
def _parse(text: str) -> StudySpec:
    # Read in the meaning of the version it was stored in (tuner.study.upgraded).
    return StudySpec.from_stored(json.loads(text))
