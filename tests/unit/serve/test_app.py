"""The server over HTTP: it only reads, it answers only whom it should, and it sends nothing outside its folders."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fibercouple.cli import app
from fibercouple.serve.server import is_loopback, resolve_token
from tests.unit.serve.conftest import get, get_json, serving, write_run

TOKEN = "a-secret-of-twenty-four-c"


@pytest.fixture
def roots(tmp_path: Path) -> list[Path]:
    runs = tmp_path / "served"
    write_run(runs / "sac-1", steps=20, total_steps=20, outcomes=["goal", "fail"])
    (runs / "sac-1" / "report.html").write_text("<script>alert(1)</script><p>report</p>")
    (runs / "sac-1" / "curve.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    (runs / "sac-1" / "script.sh").write_text("rm -rf /")
    (tmp_path / "secret.txt").write_text("outside the served folder")
    os.symlink(tmp_path / "secret.txt", runs / "sac-1" / "linked.md")
    os.symlink(tmp_path, runs / "escape")  # a link to a folder above the root
    return [runs]


def test_the_page_its_entries_and_one_entry(roots: list[Path]) -> None:
    with serving(roots) as url:
        status, headers, body = get(url + "/")
        assert status == 200 and b'<script src="/static/app.js">' in body
        assert "script-src 'self'" in headers["Content-Security-Policy"]
        assert headers["X-Content-Type-Options"] == "nosniff"
        for name in ("app.js", "style.css", "uPlot.iife.min.js", "uPlot.min.css"):
            assert get(f"{url}/static/{name}")[0] == 200
        assert get(url + "/static/catalog.py")[0] == 404
        entries = get_json(url + "/api/entries")["entries"]
        assert [(e["id"], e["kind"], e["state"]) for e in entries] == [("0/sac-1", "run", "finished")]
        page = get_json(url + "/api/entry?id=0/sac-1")
        assert page["episodes"]["episodes"] == 2 and page["evaluations"][0]["step"] == 20
        status, headers, _ = get(url + "/api/entry?id=0/sac-1")
        assert get(url + "/api/entry?id=0/sac-1", {"If-None-Match": headers["ETag"]})[0] == 304  # unchanged


@pytest.mark.parametrize(
    "entry_id",
    [
        "0/..",
        "0/../served/sac-1",
        "0/escape",
        "0/escape/served/sac-1",
        "1/sac-1",
        "/etc",
        "0//etc",
        "x/sac-1",
        "0/sac-1/checkpoints",
        "0/sac-1/../sac-1",
    ],
)
def test_ids_outside_the_served_folders_are_refused(roots: list[Path], entry_id: str) -> None:
    with serving(roots) as url:
        assert get(f"{url}/api/entry?id={entry_id}")[0] == 404
        assert get(f"{url}/api/file?id={entry_id}&name=config.toml")[0] == 404


@pytest.mark.parametrize(
    "name", ["../../secret.txt", "/etc/passwd", "linked.md", "script.sh", "steps.sqlite", "checkpoints", "a/b/c.png"]
)
def test_files_that_are_not_the_entrys_own_figures_or_reports_are_refused(roots: list[Path], name: str) -> None:
    with serving(roots) as url:
        assert get(f"{url}/api/file?id=0/sac-1&name={name}")[0] == 404


def test_an_entrys_files_are_sent_sandboxed(roots: list[Path]) -> None:
    with serving(roots) as url:
        status, headers, body = get(url + "/api/file?id=0/sac-1&name=report.html")
        assert status == 200 and b"<script>" in body  # sent as it is, but it cannot run in the page's origin
        assert headers["Content-Security-Policy"].startswith("sandbox")
        assert get(url + "/api/file?id=0/sac-1&name=curve.png")[1]["Content-Type"] == "image/png"
        status, headers, body = get(url + "/api/file?id=0/sac-1&name=config.toml")
        assert status == 200 and headers["Content-Type"].startswith("text/plain") and b"[train]" in body


def test_nothing_but_reading_is_answered(roots: list[Path]) -> None:
    with serving(roots) as url:
        for method in ("POST", "PUT", "DELETE", "PATCH"):
            assert get(url + "/api/entries", method=method)[0] == 405
        assert get(url + "/api/entries", method="HEAD")[0] == 200


def test_without_a_token_only_a_loopback_host_is_answered(roots: list[Path]) -> None:
    with serving(roots) as url:
        assert get(url + "/api/entries", {"Host": "localhost:1234"})[0] == 200
        # Any loopback address answers (serve --host 127.0.0.2 is reached as http://127.0.0.2:PORT/).
        for host in ("127.0.0.2:8050", "[::1]:8050", "127.255.0.1"):
            assert get(url + "/api/entries", {"Host": host})[0] == 200, host
        # A site whose name was rebound to 127.0.0.1 sends its own name: refused.
        for host in ("attacker.example:8050", "127.0.0.1.attacker.example", "128.0.0.1:8050"):
            status, _, body = get(url + "/api/entries", {"Host": host})
            assert status == 421 and b"127.0.0.1" in body, host


@pytest.mark.parametrize(
    ("token", "says"),
    [
        (" " * 16, "the token has 0 characters"),
        ("  short-token  \n", "the token has 11 characters"),
        ("a" * 16, "only 1 different characters"),
        ("12" * 12, "only 2 different characters"),
    ],
)
def test_a_weak_token_is_refused_from_any_source(tmp_path: Path, token: str, says: str) -> None:
    from fibercouple.errors import ConfigError
    from fibercouple.serve.server import resolve_token

    with pytest.raises(ConfigError, match=says):
        resolve_token("0.0.0.0", token, None)
    file = tmp_path / "token"
    file.write_text(token)
    with pytest.raises(ConfigError, match=says):
        resolve_token("0.0.0.0", None, file)
    good = "  " + "k3Jx-9qZ_pL2mW8vR4tY" + "\n"
    assert resolve_token("0.0.0.0", good, None) == good.strip()


def test_with_a_token_every_request_carries_it(roots: list[Path]) -> None:
    with serving(roots, token=TOKEN) as url:
        status, _, body = get(url + "/api/entries")
        assert status == 401 and b"token" in body
        assert get(url + "/")[0] == 401
        assert get(url + "/api/entries", {"Authorization": "Bearer wrong-token-of-some-length"})[0] == 401
        assert get(url + "/api/entries", {"Authorization": f"Bearer {TOKEN}"})[0] == 200
        assert get(url + "/api/entries", {"Host": "labpc.example:8050", "Authorization": f"Bearer {TOKEN}"})[0] == 200
        status, headers, _ = get(f"{url}/?token={TOKEN}")  # the link with the token: a cookie, then a clean URL
        assert status == 303 and headers["Location"] == "/"
        cookie = headers["Set-Cookie"].split(";")[0]
        assert "httponly" in headers["Set-Cookie"].lower() and "samesite=strict" in headers["Set-Cookie"].lower()
        assert get(url + "/api/entries", {"Cookie": cookie})[0] == 200
        assert get(url + "/api/entries", {"Cookie": "fibercouple_token=nope"})[0] == 401


def test_crafted_files_do_not_break_the_page(roots: list[Path]) -> None:
    crafted = roots[0] / "crafted"
    crafted.mkdir()
    (crafted / "hold.sqlite").write_bytes(b"SQLite format 3\x00" + b"\xff" * 4000)
    (crafted / "settings.json").write_text("[" * 100_000)  # deeper than any parser should follow
    with serving(roots) as url:
        entries = {e["name"]: e for e in get_json(url + "/api/entries")["entries"]}
        assert entries["crafted"]["problem"] and entries["sac-1"]["problem"] is None
        assert "cannot be read" in get_json(url + "/api/entry?id=0/crafted")["problem"]
        assert json.loads(get(url + "/api/entries")[2])  # still valid JSON, still answering


def test_the_command_refuses_what_would_expose_the_table(tmp_path: Path) -> None:
    runner = CliRunner()
    open_to_all = runner.invoke(app, ["serve", str(tmp_path), "--host", "0.0.0.0"])
    assert open_to_all.exit_code == 2 and "--token" in open_to_all.output
    short = runner.invoke(app, ["serve", str(tmp_path), "--token", "short"])
    assert short.exit_code == 2 and "at least 16" in short.output
    missing = runner.invoke(app, ["serve", str(tmp_path / "nowhere")])
    assert missing.exit_code == 2 and "does not exist" in missing.output
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    both = runner.invoke(app, ["serve", str(tmp_path), "--token", TOKEN, "--token-file", str(token_file)])
    assert both.exit_code == 2 and "not both" in both.output
    assert resolve_token("0.0.0.0", None, token_file) == TOKEN
    assert resolve_token("127.0.0.1", None, None) is None
    assert is_loopback("::1") and is_loopback("localhost") and not is_loopback("192.168.1.10")
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        nothing = runner.invoke(app, ["serve"])
    finally:
        os.chdir(cwd)
    assert nothing.exit_code == 2 and "runs, studies, commission" in nothing.output
