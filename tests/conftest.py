"""Options shared by the test suites."""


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
