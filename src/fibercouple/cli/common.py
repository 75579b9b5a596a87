"""What every command shares: the error sentences, the options every command takes, options → settings."""

from __future__ import annotations

import errno
import os
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Annotated, Any, NoReturn

import typer
from typer.core import TyperArgument, TyperGroup, TyperOption

from fibercouple.config import Config, load_config
from fibercouple.errors import ConfigError, FiberCoupleError
from fibercouple.stops import note_signal, stop_signal, stop_words


class Commands(TyperGroup):
    """The command groups: commands in the order of the workflow, errors of fibercouple's family as sentences.

    A command that raises an error of the family ends with that error's sentence: exit status 2 for a setting
    (:class:`ConfigError`), 1 for anything else of the family. Other exceptions are programming mistakes and keep
    their traceback.
    """

    def list_commands(self, ctx: Any) -> list[str]:
        """The commands in the order of the workflow (:data:`WORKFLOW`), not alphabetically."""
        rank = {name: i for i, name in enumerate(WORKFLOW)}
        return sorted(self.commands, key=lambda name: rank.get(name, len(rank)))

    def invoke(self, ctx: Any) -> Any:
        """Run the command; an error of the family becomes its sentence, SIGTERM is Ctrl-C with exit status 143."""
        previous = _stop_on_sigterm()
        try:
            try:
                return super().invoke(ctx)
            except KeyboardInterrupt:  # a stop where the command had nothing of its own to write
                fail(f"stopped by {stopped_by()}", code=130)
        except FiberCoupleError as err:
            fail(str(err), code=2 if isinstance(err, ConfigError) else 1)
        except BrokenPipeError:
            # The reader of the output went away (`fibercouple -h | head`): nothing to say, and nowhere to say it.
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            raise typer.Exit(141) from None  # 128 + SIGPIPE, as a shell reports it
        except OSError as err:
            # The file system said no (a path that cannot be made, a full disk): a sentence, not a traceback.
            fail(_file_system_sentence(err), code=1)
        except typer.Exit as done:
            if done.exit_code == 130 and stop_signal() == "SIGTERM":
                raise typer.Exit(143) from None  # 128 + SIGTERM, as a service manager expects
            raise
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)


def _file_system_sentence(err: OSError) -> str:
    where = f" {err.filename}" if err.filename else ""
    if err.errno == errno.ENOSPC:
        return (
            f"the disk is full{where and ' at' + where}: free some space, then run the same command again (what was "
            "written before, older checkpoints included, is intact)"
        )
    return f"cannot use{where}: {err.strerror or err}; choose another path (--out) or check its permissions"


def _interrupt(signum: int, frame: FrameType | None) -> None:
    note_signal("SIGTERM")
    raise KeyboardInterrupt


def _stop_on_sigterm() -> Any:
    # systemd, Slurm and `timeout` stop a command with SIGTERM: every command that moves treats it as Ctrl-C (every
    # axis stopped, its log and summary written), then exits with 143.
    note_signal("SIGINT")  # a new command: nothing has stopped it yet
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _interrupt)


def stopped_by() -> str:
    """The name of what stopped the command, for its last sentence: ``Ctrl-C`` or ``SIGTERM``."""
    return stop_words()


#: The order in which ``--help`` lists the commands: how a lab meets them, from configuring to the table's tools.
WORKFLOW = (
    *(
        "config",
        "testbed",
        "rollout",
        "align",
        "train",
        "evaluate",
        "compare",
        "hold",
        "study",
        "plot",
        "lab",
        "commission",
        "calibrate",
        "doctor",
        "serve",
    ),
    *("list", "show", "run", "status", "report"),  # study (config has show alone)
    *("check", "status", "read", "move", "neutral", "find-light", "scan", "dead-zone", "journal", "emulate"),  # lab
)


def _value_name(self: TyperOption, ctx: Any) -> str | None:
    # Help shows what an option takes in words (FILE, N, KEY=VALUE, a|b), not Python types (<list[str]>, <bool>).
    if self.metavar is not None:
        return self.metavar
    if self.is_flag:
        return None
    kind = getattr(self, "type", None)
    choices = getattr(kind, "choices", None)
    if choices:
        return "|".join(str(c) for c in choices)
    name = str(getattr(kind, "name", "value"))
    return {"integer": "N", "float": "X", "path": "PATH", "text": "TEXT"}.get(name, name.upper())


TyperOption.display_type_rich = _value_name  # type: ignore[method-assign]
TyperArgument.display_type_rich = lambda self, ctx: None  # type: ignore[method-assign]  # its name says it

#: Every command takes -h as well as --help.
CONTEXT = {"help_option_names": ["-h", "--help"]}

ConfigOption = Annotated[
    Path | None, typer.Option("--config", "-c", help="A TOML config file.", exists=False, metavar="FILE")
]
SetOption = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        "-s",
        help="Override a setting: section.key=value (repeatable), e.g. env.p_goal=0.9.",
        metavar="KEY=VALUE",
    ),
]
SeedOption = Annotated[int | None, typer.Option(min=0, help="Seed (overrides the config's seed).")]
GoalOption = Annotated[float | None, typer.Option(help="The power to reach (env.p_goal).", metavar="P")]
MaxEpisodesOption = Annotated[int, typer.Option(min=1, help="Give up after this many episodes.", metavar="N")]
AlertOption = Annotated[
    str | None,
    typer.Option(
        "--alert",
        help="Run this command on an alert (coupling lost, the laser off too long, a fault, the end), the event in "
        "FIBERCOUPLE_ALERT_* variables and as JSON on its stdin; see docs/lab.md.",
        metavar="CMD",
    ),
]
AlertAfterOption = Annotated[
    list[str] | None,
    typer.Option(
        "--alert-after",
        help="When to alert (repeatable): recouplings=N (default 3), lost=TIME (30m), laser=TIME (10m).",
        metavar="KEY=VALUE",
    ),
]


def alerter(command: str | None, after: list[str] | None, source: str) -> Any:
    """The :class:`~fibercouple.alerts.Alerter` of ``--alert`` and ``--alert-after`` (refused with a sentence)."""
    from fibercouple.alerts import Alerter, parse_alert_after

    rules = parse_alert_after(after or [])
    if after and command is None:
        fail("--alert-after sets when to alert: give the command to run with --alert CMD")
    return Alerter(command, rules, source, echo=typer.echo)


StrictOption = Annotated[
    bool,
    typer.Option(
        "--strict", help="Refuse a run whose newest checkpoint is damaged (default: use the newest intact one, said)."
    ),
]


def overrides(set_: list[str] | None, flags: dict[str, Any] | None = None) -> list[str]:
    """``--set`` values, then each flag that was given as ``key=value`` (a flag wins over ``--set``)."""
    result = list(set_ or [])
    for key, value in (flags or {}).items():
        if value is not None:
            result.append(f"{key}={value!r}")
    return result


def settings(
    config: Path | None,
    set_: list[str] | None,
    flags: dict[str, Any] | None = None,
    base: dict[str, dict[str, Any]] | None = None,
) -> Config:
    """The configuration of a command: the defaults, ``base``, ``--config``, ``--set``, then the command's own flags.

    :param flags: setting → the flag's value (None: not given), e.g. ``{"env.p_goal": goal, "seed": seed}``.
    :param base: sections' values under ``--config``'s (a fine-tune's agent, from the run it starts from).
    """
    cfg = load_config(config, overrides(set_, flags), base)
    if cfg.lab.actuators:  # each axis' settings against its kind of controller, before a command goes on
        from fibercouple.bench.lab.kinds import check_actuators

        check_actuators(cfg.lab)
    return cfg


def echo_event(kind: str, message: str) -> None:
    """Show a bench event (a laser pause or resume, a retry, a failed stop) as it happens."""
    typer.echo(message)


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``message`` as one line on standard error and end the command with exit status ``code``."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def sub_app(help_text: str) -> typer.Typer:
    """A command group (``config``, ``study``, ``lab``) with the shared conventions."""
    return typer.Typer(cls=Commands, no_args_is_help=True, help=help_text, context_settings=CONTEXT)
