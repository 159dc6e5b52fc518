"""Every SITL scenario runs against the built-in simulator, and against real PX4 SITL when
``PX4_DIR`` points to a PX4 v1.16 build (marked ``px4``; skipped, with that reason, otherwise)."""

from __future__ import annotations

import os

import pytest

from sitl.launch import NO_PX4_REASON


@pytest.fixture(params=["builtin", pytest.param("px4", marks=pytest.mark.px4)])
def backend(request: pytest.FixtureRequest) -> str:
    if request.param == "px4" and not os.environ.get("PX4_DIR"):
        pytest.skip(NO_PX4_REASON)
    return str(request.param)
