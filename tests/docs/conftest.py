"""The built site, shared by the documentation tests."""

from __future__ import annotations

import pytest

from tests.docs.site import Built, build_site


@pytest.fixture(scope="session")
def built(tmp_path_factory: pytest.TempPathFactory) -> Built:
    b = build_site(tmp_path_factory.getbasetemp() / "site")
    assert b.returncode == 0, b.log
    return b
