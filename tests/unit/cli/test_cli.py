from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fibercouple.cli import app

# Trains agents: `make test` runs these, `make test-fast` leaves them out.
pytestmark = pytest.mark.slow

runner = CliRunner()


def test_rollout_prints_a_line_per_episode_and_a_summary() -> None:
    result = runner.invoke(app, ["rollout", "--episodes", "3", "--seed", "1"])
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.splitlines() if re.match(r"^\s+\d+\s+\d\.\d{3}", line)]
    assert len(rows) == 3
    assert "summary: 3 episodes" in result.output


def test_rollout_is_reproducible_and_hold_never_moves() -> None:
    a = runner.invoke(app, ["rollout", "--episodes", "2", "--seed", "5"]).output
    b = runner.invoke(app, ["rollout", "--episodes", "2", "--seed", "5"]).output
    assert a == b
    hold = runner.invoke(app, ["rollout", "--episodes", "1", "--policy", "hold", "--set", "env.max_episode_steps=4"])
    assert hold.exit_code == 0
    assert re.search(r"^\s+1\s+(\d\.\d{3})\s+\1\s+4\s+truncated", hold.output, re.M)


def test_bad_settings_exit_with_the_key_and_value(tmp_path: Path) -> None:
    result = runner.invoke(app, ["rollout", "--set", "env.p_goal=1.3"])
    assert result.exit_code == 2
    assert "env.p_goal=1.3" in result.output
    missing = runner.invoke(app, ["rollout", "--config", str(tmp_path / "none.toml")])
    assert missing.exit_code == 2 and "does not exist" in missing.output


def test_config_show_prints_the_resolved_toml() -> None:
    result = runner.invoke(app, ["config", "show", "--set", "env.p_goal=0.9"])
    assert result.exit_code == 0
    assert "p_goal = 0.9" in result.output and "[testbed]" in result.output


TINY = ["agent.net_arch=[16]", "agent.hyperparameters={buffer_size=2000}", "train.checkpoint_every_steps=100"]


def _sets(*settings: str) -> list[str]:
    return [arg for s in settings for arg in ("--set", s)]


def test_train_then_evaluate(tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = runner.invoke(
        app,
        ["train", "--algo", "sac", "--steps", "150", "--run-dir", str(run), *_sets(*TINY, "train.eval_every_steps=0")],
    )
    assert result.exit_code == 0, result.output
    assert f"done: 150 steps in {run}" in result.output
    ev = runner.invoke(app, ["evaluate", str(run), "--protocol", "episodes", "--episodes", "3"])
    assert ev.exit_code == 0, ev.output
    assert "episodes: 3 at goal 0.85" in ev.output
    assert (run / "evaluations" / "episodes-step150.json").is_file()
    extended = runner.invoke(app, ["train", "--resume", str(run), "--steps", "200"])
    assert extended.exit_code == 0, extended.output
    assert "from step 150 to 200" in extended.output


def test_train_refuses_bad_requests(tmp_path: Path) -> None:
    bad_algo = runner.invoke(app, ["train", "--algo", "dqn", "--run-dir", str(tmp_path / "a")])
    assert bad_algo.exit_code == 2 and "agent.algo='dqn'" in bad_algo.output
    missing = runner.invoke(app, ["train", "--resume", str(tmp_path / "nope")])
    assert missing.exit_code == 1 and "does not exist" in missing.output
    mixed = runner.invoke(app, ["train", "--resume", str(tmp_path / "nope"), "--set", "env.p_goal=0.9"])
    assert mixed.exit_code == 2 and "only --steps may change" in mixed.output
    no_run = runner.invoke(app, ["evaluate", str(tmp_path / "nope")])
    assert no_run.exit_code == 1 and "does not exist" in no_run.output


def test_evaluate_ends_with_a_sentence_on_a_bench_error_or_ctrl_c(monkeypatch: pytest.MonkeyPatch) -> None:
    import fibercouple.agents.reports as reports
    from fibercouple.bench.lab.devices.errors import DeviceTimeoutError

    def no_answer(*args: object, **kwargs: object) -> None:
        raise DeviceTimeoutError("actuator m1x (KST101 26004585)", "no answer to status query")

    monkeypatch.setattr(reports, "evaluate_run", no_answer)
    failed = runner.invoke(app, ["evaluate", "runs/any"])
    assert failed.exit_code == 1
    assert "error: actuator m1x (KST101 26004585): no answer to status query" in failed.output
    assert "Traceback" not in failed.output

    def ctrl_c(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(reports, "evaluate_run", ctrl_c)
    stopped = runner.invoke(app, ["evaluate", "runs/any"])
    assert stopped.exit_code == 130
    assert "stopped by Ctrl-C before the evaluation ended; nothing was written" in stopped.output


def test_an_error_of_the_family_is_one_line_and_a_programming_error_keeps_its_traceback(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import fibercouple.agents.reports as reports
    from fibercouple.errors import CheckpointError

    def damaged(*args: object, **kwargs: object) -> None:
        raise CheckpointError("checkpoint runs/any/checkpoints/step_000000100 cannot be read")

    monkeypatch.setattr(reports, "evaluate_run", damaged)
    refused = runner.invoke(app, ["evaluate", "runs/any"])
    assert refused.exit_code == 1 and isinstance(refused.exception, SystemExit)
    assert refused.output.strip() == "error: checkpoint runs/any/checkpoints/step_000000100 cannot be read"

    def bug(*args: object, **kwargs: object) -> None:
        raise ValueError("an index went wrong")

    monkeypatch.setattr(reports, "evaluate_run", bug)
    crashed = runner.invoke(app, ["evaluate", "runs/any"])
    assert isinstance(crashed.exception, ValueError)  # not turned into an "error:" line
    assert "error:" not in crashed.output


def test_align_couples_and_its_state_carries_to_the_next_call(tmp_path: Path) -> None:
    state = tmp_path / "aligner.state"
    first = runner.invoke(app, ["align", "--goal", "0.9", "--state", str(state), "--from-reset"])
    assert first.exit_code == 0, first.output
    assert "a fresh state" in first.output and "coupled: P 0." in first.output and state.is_file()
    moves_first = int(re.search(r"after (\d+) moves", first.output).group(1))
    second = runner.invoke(app, ["align", "--goal", "0.9", "--state", str(state), "--from-reset"])
    assert second.exit_code == 0, second.output
    assert f"state from {state} (1 episode, {moves_first} moves)" in second.output
    assert int(re.search(r"after (\d+) moves", second.output).group(1)) < moves_first  # it learned the table
    rows = [line for line in second.output.splitlines() if line.strip().startswith("move")]
    assert rows and all("→ P " in line for line in rows)


def test_align_refuses_a_bad_method_and_a_foreign_state(tmp_path: Path) -> None:
    bad = runner.invoke(app, ["align", "--aligner", "magic"])
    assert bad.exit_code == 2 and "aligner.method='magic'" in bad.output
    foreign = tmp_path / "x.state"
    foreign.write_text("not a state")
    refused = runner.invoke(app, ["align", "--state", str(foreign)])
    assert refused.exit_code == 2 and f"--state {foreign} cannot be read as an aligner state" in refused.output


def test_train_with_demonstrations_shows_them(tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = runner.invoke(
        app,
        ["train", "--algo", "sac", "--steps", "120", "--run-dir", str(run), "--demos", "separable:2"]
        + _sets(*TINY, "train.eval_every_steps=0"),
    )
    assert result.exit_code == 0, result.output
    assert "demonstration 1/2 by separable" in result.output and "demonstration 2/2 by separable" in result.output
    assert f"done: 120 steps in {run}" in result.output
    bad = runner.invoke(app, ["train", "--demos", "separable", "--run-dir", str(tmp_path / "b")])
    assert bad.exit_code == 2 and "expected NAME:EPISODES" in bad.output
    again = runner.invoke(app, ["train", "--resume", str(run), "--demos", "separable:2"])
    assert again.exit_code == 2 and "its demonstrations too" in again.output


def test_help_lists_the_workflow_in_order_without_type_noise() -> None:
    result = runner.invoke(app, ["-h"], terminal_width=200)
    assert result.exit_code == 0, result.output
    listed = re.findall(r"^│ (\w[\w-]*) ", result.output, re.M)
    commands = [name for name in listed if name not in ("--version", "--help")]
    assert commands == [
        "config", "testbed", "rollout", "align", "train", "evaluate", "compare", "hold", "study", "plot", "lab",
        "commission", "calibrate", "doctor", "serve",
    ]  # fmt: skip
    assert "guard" not in commands  # the former name of hold still runs, but is not listed
    for command in ("train", "hold", "evaluate", "compare", "lab scan", "serve"):
        shown = runner.invoke(app, [*command.split(), "--help"], terminal_width=200).output
        assert "<bool>" not in shown and "<list" not in shown and "<str>" not in shown and "<int" not in shown, shown
    assert "KEY=VALUE" in runner.invoke(app, ["train", "-h"], terminal_width=200).output


def test_version() -> None:
    from importlib.metadata import version

    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.strip() == f"fibercouple {version('fibercouple')}"


def test_evaluate_takes_a_step_in_the_run_and_test_conditions_of_its_own(tmp_path: Path) -> None:
    run = tmp_path / "run"
    trained = runner.invoke(
        app, ["train", "--algo", "sac", "--steps", "100", "--out", str(run), *_sets(*TINY, "train.eval_every_steps=0")]
    )
    assert trained.exit_code == 0, trained.output
    conditions = tmp_path / "harsh.toml"
    conditions.write_text("[testbed]\nnoise_factor = 3.0\n[env]\np_goal = 0.8\n")
    result = runner.invoke(
        app, ["evaluate", f"{run}:100", "--protocol", "episodes", "--episodes", "3", "--config", str(conditions)]
    )
    assert result.exit_code == 0, result.output
    assert "episodes: 3 at goal 0.8" in result.output  # the test's conditions, not the run's 0.85
    saved = (run / "evaluations" / "episodes-step100.json").read_text()
    assert '"goal": 0.8,' in saved and '"step": 100,' in saved
    twice = runner.invoke(app, ["evaluate", f"{run}:100", "--step", "100"])
    assert twice.exit_code == 2 and "the step is given twice" in twice.output


def test_lab_commands_without_a_lab_configuration_say_what_they_need() -> None:
    for command in (["lab", "check"], ["lab", "scan", "--axis", "m1x"], ["lab", "find-light"]):
        result = runner.invoke(app, command)
        assert result.exit_code == 2, result.output
        assert "needs a lab configuration (bench.kind = 'lab'" in result.output


def test_hold_refuses_a_goal_the_testbed_cannot_reach(tmp_path: Path) -> None:
    align = runner.invoke(app, ["align", "--goal", "0.95"])
    hold = runner.invoke(app, ["hold", "--aligner", "quadratic", "--goal", "0.95", "--out", str(tmp_path / "h")])
    for result in (align, hold):
        assert result.exit_code == 2 and "env.p_goal=0.95 is not below the testbed's peak" in result.output
    assert not (tmp_path / "h").exists()


def test_align_refuses_a_state_path_it_could_not_write_before_anything_moves(tmp_path: Path) -> None:
    folder = runner.invoke(app, ["align", "--state", str(tmp_path)])
    assert folder.exit_code == 2 and f"--state {tmp_path} is a folder" in folder.output
    assert "align:" not in folder.output  # refused before the aligner started
    nowhere = runner.invoke(app, ["align", "--state", str(tmp_path / "no" / "such" / "a.state")])
    assert nowhere.exit_code == 2 and "does not exist" in nowhere.output


def test_config_show_lists_every_key_and_checks_what_train_checks() -> None:
    import tomllib

    from fibercouple.config import Config

    shown = runner.invoke(app, ["config", "show"])
    assert shown.exit_code == 0
    assert "# precision = none: " in shown.output and "# demos = none: " in shown.output
    assert "# start = none: " in shown.output and "# net_arch = none: " in shown.output
    assert Config.model_validate(tomllib.loads(shown.output)) == Config()  # the comments change nothing
    refused = runner.invoke(app, ["config", "show", "--set", "agent.hyperparameters={lr=1e-3}"])
    assert refused.exit_code == 2 and "lr not accepted by tqc" in refused.output


def test_paths_that_cannot_be_used_end_with_a_sentence(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("")
    for command in (
        ["hold", "--aligner", "quadratic", "--duration", "1m", "--out", str(a_file)],
        ["compare", "--aligners", "quadratic", "--tries", "1", "--out", str(a_file / "x")],
        ["train", "--steps", "10", "--out", str(a_file / "run")],
    ):
        result = runner.invoke(app, command)
        assert (result.exit_code == 1 and result.exception is None) or isinstance(result.exception, SystemExit)
        assert f"cannot use {a_file}" in result.output and "Traceback" not in result.output, result.output
    monkeypatch.setenv("FIBERCOUPLE_LOCK_DIR", str(a_file / "locks"))
    lab = Path(__file__).resolve().parents[3] / "examples" / "lab-emulated.toml"
    locked = runner.invoke(app, ["lab", "check", "--config", str(lab)])
    assert locked.exit_code == 1 and "cannot be made at" in locked.output and "FIBERCOUPLE_LOCK_DIR" in locked.output


def test_a_full_disk_is_a_sentence() -> None:
    import errno

    from fibercouple.cli.common import _file_system_sentence

    sentence = _file_system_sentence(OSError(errno.ENOSPC, "No space left on device", "runs/a/checkpoints"))
    assert sentence.startswith("the disk is full at runs/a/checkpoints: free some space")


def test_a_residual_agent_is_an_agent_for_every_command(tmp_path: Path) -> None:
    run = tmp_path / "residual"
    sets = _sets(*TINY, "train.eval_every_steps=0", "agent.residual='quadratic'", "train.learner='async'")
    trained = runner.invoke(app, ["train", "--algo", "sac", "--steps", "120", "--run-dir", str(run), *sets])
    assert trained.exit_code == 0, trained.output
    evaluated = runner.invoke(app, ["evaluate", str(run), "--tries", "3"])
    assert evaluated.exit_code == 0, evaluated.output
    compared = runner.invoke(
        app, ["compare", str(run), "--aligners", "quadratic", "--tries", "3", "--out", str(tmp_path / "cmp")]
    )
    assert compared.exit_code == 0, compared.output
    assert "residual@120" in compared.output and "quadratic" in compared.output
    held = runner.invoke(
        app,
        ["hold", str(run), "--duration", "60s", "--period", "10s", "--goal", "0.85", "--out", str(tmp_path / "hold")],
    )
    assert held.exit_code == 0, held.output
    tuned = runner.invoke(
        app, ["train", "--init-from", str(run), "--steps", "60", "--run-dir", str(tmp_path / "tuned"), *sets]
    )
    assert tuned.exit_code == 0, tuned.output


def test_no_help_text_loses_a_bracketed_word_to_markup() -> None:
    import click
    import typer.main

    def texts(command: click.Command, path: str) -> list[tuple[str, str]]:
        found = [(path, command.help or "")] + [
            (f"{path} {p.name}", getattr(p, "help", "") or "") for p in command.params
        ]
        if isinstance(command, click.Group):
            for name, sub in command.commands.items():
                found += texts(sub, f"{path} {name}")
        return found

    # Rich takes [word] for a style and drops it: a section or key in brackets must be written \[word].
    markup = re.compile(r"(?<!\\)\[[A-Za-z/][^\]]*\]")
    eaten = [(where, m.group(0)) for where, text in texts(typer.main.get_command(app), "fibercouple")
             for m in markup.finditer(text)]  # fmt: skip
    assert eaten == []
    shown = runner.invoke(app, ["train", "-h"], terminal_width=200).output
    assert "[agent]" in shown  # rendered, not taken for a style
