"""Shared pytest helpers.

Optional tools (cross compilers, C++ compilers, ...) are looked up with the
``require_executable`` fixture: a missing tool skips the test with the reason, except
when the environment variable ``CI`` is ``true``, where it fails -- CI must run
everything.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable

import pytest


def in_ci() -> bool:
    """Whether the tests run in CI (``CI=true``), where optional tools are mandatory."""
    return os.environ.get("CI", "").strip().lower() == "true"


@pytest.fixture
def require_executable() -> Callable[[str, str], str]:
    """Return ``find(name, why)``: the path of executable ``name``, or skip/fail.

    ``why`` says what the tool is needed for and goes into the skip or failure message.
    """

    def find(name: str, why: str) -> str:
        path = shutil.which(name)
        if path is not None:
            return path
        message = f"{name} not found on PATH; needed for {why}"
        if in_ci():
            pytest.fail(f"{message} (CI=true: optional tools are mandatory)")
        pytest.skip(message)

    return find


@pytest.fixture(scope="session")
def library():  # noqa: ANN201 - the bindings' Library
    """The cffi bindings over the committed generated/ (built once per session, cached)."""
    from quadstep.codegen import bindings

    return bindings.load()
