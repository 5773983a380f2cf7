"""Options and fixtures shared by the test suites."""

import pytest


def pytest_addoption(parser):
    group = parser.getgroup("truss", "truss toolkit targets")
    group.addoption(
        "--target",
        default="firmware",
        choices=("firmware", "sil", "board"),
        help="target of tests/conformance: firmware (ELF in simavr, default), sil (Python SIL "
        "emulator) or board (a real board on --port)",
    )
    group.addoption("--port", default=None, help="serial port of a real board (--target board)")


@pytest.fixture(scope="module")
def short_tasks():
    """Short versions of the table tasks (`ga_helpers.TASK_NAMES`), registered for a module."""
    from ga_helpers import register_short_tasks, unregister_short_tasks

    register_short_tasks()
    yield
    unregister_short_tasks()
