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


@pytest.fixture
def require_netem() -> Callable[[], None]:
    """Return ``check()``: skip unless netem works in a network namespace here.

    A machine without the *tools* (``ip``, ``tc`` of iproute2) fails under ``CI=true``, as
    for every optional tool; a kernel without ``sch_netem`` or without the privilege to
    create namespaces skips with the reason everywhere (the issue allows that: "a netem test
    that cannot run says why when it skips").
    """
    from quadstep.teleop import netem

    def check() -> None:
        reason = netem.probe()
        if reason is None:
            return
        if isinstance(netem.find_tools(), str) and in_ci():
            pytest.fail(f"iproute2 is missing (CI=true: optional tools are mandatory): {reason}")
        pytest.skip(f"netem in a network namespace is not available here: {reason}")

    return check


@pytest.fixture(scope="session")
def library():  # noqa: ANN201 - the bindings' Library
    """The cffi bindings over the committed generated/ (built once per session, cached)."""
    from quadstep.codegen import bindings

    return bindings.load()
