"""Every fault of ``fibercouple lab emulate --fault`` during a short training on the emulated table.

Usage: python benchmarks/fault_drill.py [--at-step 65] [--steps 200] [--kind kst101|kim101|picomotor8742]
                                        [--cases-only] [--out benchmarks/results/fault_drill.json]

For each fault the real drivers (pylablib, pyvisa-py) train SAC against the wire-level emulators in this process;
the fault starts at a training step (``--at-step``). The table printed and saved:

* outcome — what the run did: went on (retried, paused) or stopped with an error;
* stopped in ms — from the fault until every reachable controller had received its first stop (a KST101's
  MOVE_STOP, a KIM101's move to where the channel stands, an 8742's ST); "—" when the
  run went on, as no stop was needed; "unreachable" when no controller could be reached (the table vanished: a cube
  then ends its bounded move by itself);
* checkpoint — the step of the checkpoint the run left (its emergency checkpoint when it stopped);
* resumed — whether ``train --resume`` then continued from it, after the fault was cleared (for ``vanish``, on a new
  emulated table at the same addresses);
* transitions lost — steps that happened before the stop but are not in the checkpoint.

``drop@m2x while connecting`` loses the controller's first reply, before training starts (a retried connection).
``--kind kim101`` or ``picomotor8742`` runs the drill on a table of one such controller (its four channels), where
a fault of one axis's controller is a fault of all four; the cases around the training are run with ``kst101`` only.

Then the cases around the training, each with what it must do and whether it held:

* a truncated newest ``model.zip`` under ``evaluate``, ``compare`` and ``hold``: each says which file is damaged and
  which step it used instead, and ``--strict`` refuses;
* ``train --resume`` after the newest checkpoint lost its ``meta.json``, or its whole folder: it resumes from the older
  one, keeps every logged step after it (``set_aside_steps``) and says so, and keeps the damaged folder beside;
* a hold whose disk fills after 100 readings: every axis stopped, one sentence, a ``fault`` alert, the summary;
* Ctrl-C right after a laser pause ended (``hold`` on the emulated table): the ``laser_resume`` event is in the log;
* SIGTERM to ``hold`` on the emulated table: exit status 143, every axis told to stop, the summary written, which
  says ``sigterm``;
* Ctrl-C during demonstrations (``--demos quadratic:6`` on the emulated table): a checkpoint of the last whole
  demonstration, and ``--resume`` runs the rest before the agent's own steps.

``--cases-only`` runs these cases without the drill of faults.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch

from fibercouple.agents.progress import Reporter
from fibercouple.agents.train import train
from fibercouple.bench.emulators import EmulatedLab
from fibercouple.bench.emulators.faults import Fault, FaultSchedule, apply
from fibercouple.config import Config, config_from_dict, config_to_dict, load_config, save_config
from fibercouple.errors import FiberCoupleError
from fibercouple.store.run_dir import RunDir
from fibercouple.store.steplog import StepLog

MOVE_STOP = 0x0465
#: The drill: each fault as ``lab emulate --fault`` would take it, and how long a passing one lasts (s).
DRILL = [
    ("drop@m1y:0x2", Fault("drop", "m1y", count=2)),
    ("freeze@m2x", Fault("freeze", "m2x")),
    ("laser-off:0+2", Fault("laser-off", duration_s=2.0)),
    ("nan@fiber", Fault("nan", "fiber")),
    ("over-range@fiber", Fault("over-range", "fiber")),
    ("nan@reference:0+2", Fault("nan", "reference", duration_s=2.0)),
    ("vanish", Fault("vanish")),
    ("drop@m2x while connecting", Fault("drop", "m2x", count=1)),
]
#: The faults that start before the training does (at the first connection).
BEFORE_START = {"drop@m2x while connecting"}
TIMING = {
    "laser_poll_s": 0.05,
    "laser_settle_s": 0.1,
    "laser_timeout_s": 30.0,
    "io_timeout_s": 0.5,
    "retries": 2,
    "retry_backoff_s": 0.05,
}


@dataclass
class DrillResult:
    fault: str
    outcome: str
    stopped_ms: float | None
    checkpoint: int | None
    resumed: bool | None
    transitions_lost: int | None


class FaultAt(Reporter):
    """A silent progress display that starts the fault at a training step."""

    def __init__(self, step: int, lab: EmulatedLab, fault: Fault) -> None:
        super().__init__(1, stream=io.StringIO(), live=False)
        self.at, self.lab, self.fault = step, lab, fault
        self.fired_at: float | None = None
        self.schedule: FaultSchedule | None = None

    def update(self, step: int, *args: object) -> None:
        if step == self.at and self.fired_at is None:
            self.fired_at = time.monotonic()
            if self.fault.duration_s is None:
                apply(self.lab, self.fault)
            else:
                self.schedule = FaultSchedule(self.lab, [self.fault], report=lambda message: None)
                self.schedule.start()


def _config(lab: EmulatedLab, steps: int) -> Config:
    data = config_to_dict(
        load_config(
            None,
            [
                "agent.algo=sac",
                "agent.net_arch=[64, 64]",
                "agent.device='cpu'",
                f"train.total_steps={steps}",
                "train.checkpoint_every_steps=20",
                "train.eval_every_steps=0",
            ],
        )
    )
    data["bench"] = {"kind": "lab"}
    data["lab"] = {**lab.lab_config().model_dump(mode="json", exclude_none=True), **TIMING}
    return config_from_dict(data)


def _clear(lab: EmulatedLab, fault: Fault) -> None:
    for controller in lab.controllers:
        controller.faults.frozen = False
    assert lab.fiber is not None and lab.reference is not None
    for meter in (lab.fiber, lab.reference):
        meter.faults.nan = meter.faults.over_range = False
    lab.laser(True)


def drill(name: str, fault: Fault, at_step: int, steps: int, root: Path, kind: str = "kst101") -> DrillResult:
    lab = EmulatedLab(Config(), velocity_steps_per_s=200_000.0, actuator_kind=kind)  # type: ignore[arg-type]
    lab.start()
    run = root / name.replace("@", "-").replace(":", "-").replace("+", "-")
    cfg = _config(lab, steps)
    reporter = FaultAt(-1 if name in BEFORE_START else at_step, lab, fault)
    if name in BEFORE_START:
        reporter.fired_at = time.monotonic()
        apply(lab, fault)
    error: str | None = None
    try:
        train(cfg, run, reporter=reporter)
    except FiberCoupleError as err:
        error = str(err).splitlines()[0]
    finally:
        if reporter.schedule is not None:
            reporter.schedule.cancel()
    assert reporter.fired_at is not None, "the fault never fired"
    # Each controller's first stop after the fault: when every reachable axis had been told to stop.
    first_stops = [min((t for t in c.stop_times if t >= reporter.fired_at), default=None) for c in lab.controllers]
    stops = [t for t in first_stops if t is not None]
    checkpoints = sorted(int(p.name.split("_")[1]) for p in (run / "checkpoints").glob("step_*"))
    checkpoint = checkpoints[-1] if checkpoints else None
    if error is None:
        lab.close()
        return DrillResult(name, f"went on to step {steps}", None, checkpoint, None, 0)
    log = StepLog(run / "steps.sqlite")
    logged = log.query("SELECT MAX(step) FROM steps")[0][0] or 0
    log.close()
    # Clear the fault (or, for a table that vanished, bring up a new one at the same addresses) and resume.
    if fault.kind == "vanish":
        lab.close()
        lab = EmulatedLab(cfg, velocity_steps_per_s=200_000.0, ports=True)
        lab.start()
    else:
        _clear(lab, fault)
    try:
        resumed_cfg = RunDir.open(run).config([f"train.total_steps={(checkpoint or 0) + 20}"])
        resumed = train(resumed_cfg, run, resume=True, reporter=Reporter(1, stream=io.StringIO(), live=False))
        resumed_ok = resumed.steps == (checkpoint or 0) + 20
    except FiberCoupleError:
        resumed_ok = False
    finally:
        lab.close()
    return DrillResult(
        name,
        f"stopped: {error[:70]}",
        round((max(stops) - reporter.fired_at) * 1000, 1) if stops else None,
        checkpoint,
        resumed_ok,
        max(0, logged - (checkpoint or 0)),
    )


@dataclass
class CaseResult:
    case: str
    expected: str
    held: bool
    seen: str


def _command(*args: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "fibercouple.cli", *args], capture_output=True, text=True, timeout=timeout_s
    )


def damaged_newest_checkpoint(root: Path) -> list[CaseResult]:
    cfg = load_config(
        None,
        [
            "agent.algo=sac",
            "agent.net_arch=[16]",
            "agent.device='cpu'",
            "train.total_steps=200",
            "train.checkpoint_every_steps=100",
            "train.eval_every_steps=0",
        ],
    )
    run = root / "damaged"
    train(cfg, run, reporter=Reporter(1, stream=io.StringIO(), live=False))
    newest = run / "checkpoints" / "step_000000200" / "model.zip"
    newest.write_bytes(newest.read_bytes()[:100])
    said, used = f"checkpoint {newest.parent} is damaged", "using the checkpoint of step 100"
    results = []
    for name, command in (
        ("evaluate", ["evaluate", str(run), "--protocol", "episodes", "--episodes", "2"]),
        ("compare", ["compare", str(run), "--tries", "2", "--out", str(root / "compare")]),
        ("hold", ["hold", str(run), "--duration", "1m", "--out", str(root / "hold")]),
    ):
        loose = _command(*command)
        strict = _command(*command[:2], "--strict", *command[2:])
        held = loose.returncode == 0 and said in loose.stdout and used in loose.stdout
        held = held and strict.returncode == 1 and "--strict: refused" in strict.stdout + strict.stderr
        results.append(
            CaseResult(
                f"truncated newest model.zip, {name}",
                "names the file and the step used; --strict refuses",
                held,
                f"exit {loose.returncode} / --strict exit {strict.returncode}",
            )
        )
    return results


def resume_from_an_older_checkpoint(root: Path) -> list[CaseResult]:
    """The newest checkpoint loses its meta.json, or is deleted: the resume keeps the logged steps it does not cover."""
    import shutil
    import sqlite3

    results = []
    for how in ("meta.json deleted", "folder deleted"):
        cfg = load_config(
            None,
            ["agent.algo=sac", "agent.net_arch=[16]", "agent.device='cpu'", "train.total_steps=300",
             "train.checkpoint_every_steps=100", "train.eval_every_steps=0"],
        )  # fmt: skip
        run = root / f"older-{how.split()[0]}"
        train(cfg, run, reporter=Reporter(1, stream=io.StringIO(), live=False))
        newest = run / "checkpoints" / "step_000000300"
        if how == "meta.json deleted":
            (newest / "meta.json").unlink()
        else:
            shutil.rmtree(newest)
        with sqlite3.connect(run / "steps.sqlite") as db:
            before = db.execute("SELECT step, power FROM steps WHERE step > 200 ORDER BY step").fetchall()
        done = _command("train", "--resume", str(run), "--steps", "350")
        with sqlite3.connect(run / "steps.sqlite") as db:
            kept = db.execute("SELECT step, power FROM set_aside_steps ORDER BY step").fetchall()
        said = "they are kept in" in done.stdout and (how == "folder deleted" or "is damaged" in done.stdout)
        intact = how == "folder deleted" or any(
            p.name.startswith("damaged-step_000000300") for p in newest.parent.iterdir()
        )
        held = done.returncode == 0 and kept == before and said and intact
        results.append(
            CaseResult(
                f"train --resume, newest checkpoint's {how}",
                "resume from step 200; the 100 logged steps after it kept and said; a damaged folder kept beside",
                held,
                f"exit {done.returncode}, {len(kept)} of {len(before)} steps kept",
            )
        )
    return results


def full_disk_hold(root: Path) -> CaseResult:
    """A hold whose disk fills: the axes stop, one sentence, a fault alert, the summary where it fits."""
    import sqlite3

    import numpy as np

    from fibercouple.alerts import Alerter
    from fibercouple.aligners import make_aligner
    from fibercouple.env import make_env
    from fibercouple.errors import RunAbortedError
    from fibercouple.holding import HoldSettings, hold_coupling
    from fibercouple.store.holdlog import HoldLog

    original, written = HoldLog.reading, [0]

    def full_after_100(self: HoldLog, time_s: float, power: float, phase: str = "watch") -> None:
        written[0] += 1
        if written[0] > 100:
            raise sqlite3.OperationalError("database or disk is full")
        original(self, time_s, power, phase)

    HoldLog.reading = full_after_100  # type: ignore[method-assign]
    cfg = load_config("examples/testbed-drifting.toml", [])
    alerter = Alerter(None)
    settings = HoldSettings(threshold=0.85, recouple_goal=0.9, period_s=10.0, duration_s=86400.0)
    said = ""
    try:
        hold_coupling(make_env(cfg), make_aligner(cfg, np.random.default_rng(0)), settings, root / "full-hold",
                      seed=0, stream=io.StringIO(), alerter=alerter)  # fmt: skip
    except RunAbortedError as err:
        said = str(err)
    finally:
        HoldLog.reading = original  # type: ignore[method-assign]
    alerts = [a["kind"] for a in alerter.sent]
    summary = (root / "full-hold" / "summary.json").is_file()
    held = "disk is full" in said and "every axis was told to stop" in said and alerts == ["fault"] and summary
    return CaseResult(
        "hold, the disk fills after 100 readings",
        "every axis stopped, one sentence, a fault alert, the summary written",
        held,
        f"{'sentence' if said else 'no sentence'}, alerts {alerts}, summary {'written' if summary else 'missing'}",
    )


def _emulated_hold(root: Path, name: str) -> tuple[EmulatedLab, list[str], subprocess.Popen[str], Path]:
    lab = EmulatedLab(Config(), velocity_steps_per_s=200_000.0)
    lab.start()
    cfg = config_from_dict(
        {
            **config_to_dict(Config()),
            "bench": {"kind": "lab"},
            "lab": {**lab.lab_config().model_dump(mode="json", exclude_none=True), **TIMING},
        }
    )
    path = root / f"{name}.toml"
    save_config(cfg, path)
    out = root / name
    proc = subprocess.Popen(
        [sys.executable, "-m", "fibercouple.cli", "hold", "--aligner", "quadratic", "--config", str(path)]
        + ["--period", "0.2s", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    return lab, [], proc, out


def _read_until(proc: subprocess.Popen[str], lines: list[str], text: str) -> None:
    assert proc.stdout is not None
    while not any(text in line for line in lines):
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            raise RuntimeError("".join(lines))
        lines.append(line)


def ctrl_c_right_after_an_event(root: Path) -> CaseResult:
    lab, lines, proc, out = _emulated_hold(root, "event")
    try:
        _read_until(proc, lines, "hold: quadratic on the table")
        lab.laser(False)
        _read_until(proc, lines, "pausing until")
        lab.laser(True)
        _read_until(proc, lines, "resuming")
        proc.send_signal(signal.SIGINT)  # at once, right after the line
        proc.communicate(timeout=60)
    finally:
        lab.close()
    with sqlite3.connect(out / "hold.sqlite") as db:
        kinds = [k for (k,) in db.execute("SELECT kind FROM events")]
    held = proc.returncode == 130 and "laser_resume" in kinds
    return CaseResult("Ctrl-C right after a shown event", "the event is in the log", held, f"events {kinds}")


def sigterm_to_hold(root: Path) -> CaseResult:
    lab, lines, proc, out = _emulated_hold(root, "sigterm")
    try:
        _read_until(proc, lines, "hold: quadratic on the table")
        time.sleep(1.0)
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        output = proc.communicate(timeout=60)[0]
        stops = [
            min((r.time_s for r in c.received if r.message_id == MOVE_STOP and r.time_s >= sent), default=None)
            for c in lab.controllers
        ]
    finally:
        lab.close()
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    held = proc.returncode == 143 and all(t is not None for t in stops) and summary.get("stopped_by") == "sigterm"
    held = held and "Traceback" not in output
    return CaseResult(
        "SIGTERM to hold on the table",
        "exit 143, every axis told to stop, summary written",
        held,
        f"exit {proc.returncode}, {sum(t is not None for t in stops)}/4 axes stopped",
    )


def ctrl_c_during_demonstrations(root: Path) -> CaseResult:
    from fibercouple.agents.callbacks import StopRequest

    lab = EmulatedLab(Config(), velocity_steps_per_s=200_000.0)
    lab.start()
    try:
        cfg = _config(lab, 120)
        cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update={"demos": "quadratic:6"})})
        stop = StopRequest()

        class StopAtSecondDemo(Reporter):
            def line(self, message: str) -> None:
                if message.startswith("demonstration 2/6"):
                    stop.request("SIGINT")

        run = root / "demos"
        first = train(cfg, run, stop=stop, reporter=StopAtSecondDemo(1, stream=io.StringIO(), live=False))
        resumed = train(
            RunDir.open(run).config(), run, resume=True, reporter=Reporter(1, stream=io.StringIO(), live=False)
        )
    finally:
        lab.close()
    log = StepLog(run / "steps.sqlite")
    demos = log.query("SELECT COUNT(*) FROM episodes WHERE source = 'demo:quadratic'")[0][0]
    log.close()
    held = first.interrupted and first.checkpoint is not None and resumed.steps == 120 and demos == 6
    return CaseResult(
        "Ctrl-C during --demos quadratic:6",
        "a checkpoint of the last whole demonstration; --resume runs the rest",
        held,
        f"stopped at step {first.checkpoint.step if first.checkpoint else None}, {demos}/6 demonstrations after resume",
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--at-step", type=int, default=65)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--kind", choices=["kst101", "kim101", "picomotor8742"], default="kst101")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/fault_drill.json"))
    parser.add_argument("--cases-only", action="store_true", help="only the cases around the training")
    args = parser.parse_args()
    torch.set_num_threads(1)
    os.environ.setdefault("FIBERCOUPLE_LOCK_DIR", tempfile.mkdtemp(prefix="fibercouple-drill-locks-"))
    results = []
    with tempfile.TemporaryDirectory(prefix="fibercouple-drill-") as root:
        for name, fault in () if args.cases_only else DRILL:
            t0 = time.monotonic()
            results.append(drill(name, fault, args.at_step, args.steps, Path(root), args.kind))
            print(f"  {name}: done in {time.monotonic() - t0:.0f} s", flush=True)
    header = f"{'fault':<27} {'stopped in ms':>13} {'checkpoint':>10} {'resumed':>8} {'transitions lost':>16}  outcome"
    print(header)
    for r in results:
        gone = r.stopped_ms is None and r.outcome.startswith("stopped")
        stopped = "unreachable" if gone else "—" if r.stopped_ms is None else f"{r.stopped_ms:.0f}"
        resumed = "—" if r.resumed is None else ("yes" if r.resumed else "NO")
        checkpoint = "—" if r.checkpoint is None else str(r.checkpoint)
        print(f"{r.fault:<27} {stopped:>13} {checkpoint:>10} {resumed:>8} {r.transitions_lost!s:>16}  {r.outcome}")
    cases: list[CaseResult] = []
    with tempfile.TemporaryDirectory(prefix="fibercouple-drill-") as root:
        for case in (
            ()
            if args.kind != "kst101"
            else (
                damaged_newest_checkpoint,
                resume_from_an_older_checkpoint,
                lambda r: [full_disk_hold(r)],
                lambda r: [ctrl_c_right_after_an_event(r)],
                lambda r: [sigterm_to_hold(r)],
                lambda r: [ctrl_c_during_demonstrations(r)],
            )
        ):
            cases += case(Path(root))
    print(f"\n{'case':<44} {'held':>5}  expected; seen")
    for c in cases:
        print(f"{c.case:<44} {'yes' if c.held else 'NO':>5}  {c.expected}; {c.seen}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps({"faults": [asdict(r) for r in results], "cases": [asdict(c) for c in cases]}, indent=2)
    )
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
