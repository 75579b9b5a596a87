"""The page's server in a thread of the test, and folders written by the package's own writers."""

from __future__ import annotations

import json
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import uvicorn

from fibercouple.config import Config, save_config
from fibercouple.serve.app import make_app
from fibercouple.serve.server import bind
from fibercouple.store.steplog import StepLog


@contextmanager
def serving(roots: list[Path], token: str | None = None) -> Iterator[str]:
    """``make_app(roots, token)`` on a free loopback port for the ``with`` block; yields its base URL."""
    sock = bind("127.0.0.1", 0)
    server = uvicorn.Server(uvicorn.Config(make_app(roots, token), log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline, "the server did not start"
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        sock.close()


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args: Any, **kwargs: Any) -> None:
        return None


_OPENER = urllib.request.build_opener(_NoRedirect)


def get(url: str, headers: dict[str, str] | None = None, method: str = "GET") -> tuple[int, Any, bytes]:
    """(status, headers, body) of one request; redirects are not followed."""
    request = urllib.request.Request(url, headers=headers or {}, method=method)
    try:
        with _OPENER.open(request, timeout=30) as response:
            return response.status, response.headers, response.read()
    except urllib.error.HTTPError as err:
        return err.code, err.headers, err.read()


def get_json(url: str) -> Any:
    status, _, body = get(url)
    assert status == 200, body
    return json.loads(body)


def write_run(folder: Path, steps: int, total_steps: int, outcomes: list[str], error: bool = False) -> Path:
    """A training run folder as ``train`` writes it: config, manifest, and a step log of ``steps`` steps."""
    cfg = Config().model_copy(update={"train": Config().train.model_copy(update={"total_steps": total_steps})})
    folder.mkdir(parents=True)
    save_config(cfg, folder / "config.toml")
    (folder / "manifest.json").write_text(json.dumps({"seed": 0, "algorithm": "sac"}))
    log = StepLog(folder / "steps.sqlite")
    for step in range(1, steps + 1):
        log.log_step(
            step,
            1 + (step - 1) // 10,
            1 + (step - 1) % 10,
            0.9,
            0.5,
            -0.1,
            0.5,
            0.6,
            0.5,
            [1, 0, 0, 0],
            [step, 0, 0, 0],
            0,
            float(step),
            None,
            learner={"updates": 2, "learn_s": 0.1, "wait_s": 0.0},
        )
    for i, outcome in enumerate(outcomes, 1):
        log.log_episode(
            episode=i,
            start_step=10 * i - 9,
            end_step=10 * i,
            steps=10,
            start_power=0.3,
            end_power=0.9,
            outcome=outcome,
            goal=0.9,
            episode_return=1.0,
            normalized_return=0.5 if outcome == "goal" else -0.5,
            reset_moves=1,
            reset_s=0.1,
            reset_phases=(),
            time_s=1.0,
        )
    log.log_evaluation(
        step=steps,
        goal=0.9,
        episodes=10,
        p_goal=0.7,
        p_fail=0.1,
        mean_final_power=0.8,
        mean_return=1.0,
        median_steps_to_goal=5.0,
        wall_s=1.0,
    )
    if error:
        log.log_event(steps, "error", "actuator m1x: no answer")
    log.close()
    return folder
