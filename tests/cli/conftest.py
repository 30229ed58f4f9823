"""The workspace of the reliability tests, built once per session (``reliability.build_workspace``)."""
from __future__ import annotations

import pytest

from reliability import Workspace, build_workspace


@pytest.fixture(scope="session")
def workspace(tmp_path_factory) -> Workspace:
    return build_workspace(tmp_path_factory.mktemp("workspace"))
