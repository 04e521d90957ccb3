"""What other layers need of the tuner without importing Optuna or SQLAlchemy.

Why a module of its own: ``api.settings`` (read by every ``sdre-tune`` command) needs the
default storage URL, and ``tuner.storage``, where it belongs, imports both (0.45 s).
"""

from __future__ import annotations

#: The storage of a study or a service when none is given: a SQLite file in the working folder.
DEFAULT_STORAGE = "sqlite:///sdre-tune.db"
