"""Headless Chromium through Selenium, for the tests and the benchmark of the live page.

Debian's ``chromium`` and ``chromium-driver`` (``apt-get install chromium chromium-driver``) are used as they are:
no browser or driver is downloaded. Without them :data:`MISSING` says what is missing and the browser tests skip.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
try:
    import selenium  # noqa: F401

    _SELENIUM = True
except ImportError:  # pragma: no cover - the dev extra installs it
    _SELENIUM = False
MISSING = (
    None
    if CHROMIUM and CHROMEDRIVER and _SELENIUM
    else "needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver) and selenium"
)
T = TypeVar("T")


def browser(width: int = 1280, height: int = 1000) -> Any:
    """A headless Chromium driven by Selenium (quit it when done)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        options.add_argument(argument)
    options.add_argument(f"--window-size={width},{height}")
    options.binary_location = str(CHROMIUM)
    return webdriver.Chrome(options=options, service=Service(str(CHROMEDRIVER)))


def wait_for(what: str, probe: Callable[[], T | None], timeout_s: float = 60.0, every_s: float = 0.1) -> T:
    """The first truthy value of ``probe()``, tried every ``every_s`` seconds; fails after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            value = probe()
        except Exception:  # an element not there yet, a page still loading
            value = None
        if value:
            return value
        assert time.monotonic() < deadline, f"waited {timeout_s:g} s for {what}"
        time.sleep(every_s)


def free_port() -> int:
    """A loopback port that is free now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    """``fibercouple ARGS`` in a subprocess, its output into ``log`` (a pipe nobody reads would fill and block it)."""
    from tests.conftest import default_ctrl_c

    with log.open("wb") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "fibercouple.cli", *args],
            stdout=out,
            stderr=subprocess.STDOUT,
            preexec_fn=default_ctrl_c,
        )


def stop(proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    """Ctrl-C, then wait for the end (killed if it does not come)."""
    import signal

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
