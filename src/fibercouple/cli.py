"""The ``fibercouple`` command. Thin: it parses, then calls into the layers."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, NoReturn

import numpy as np
import typer
from typer.core import TyperGroup

from fibercouple.config import Config, dump_config, load_config
from fibercouple.errors import ConfigError, FiberCoupleError


class _Commands(TyperGroup):
    """Ends every command that raises an error of fibercouple's family with that error's sentence.

    Exit status 2 for a setting (:class:`ConfigError`), 1 for anything else of the family. Other exceptions are
    programming mistakes and keep their traceback.
    """

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except FiberCoupleError as err:
            _fail(str(err), code=2 if isinstance(err, ConfigError) else 1)


app = typer.Typer(
    cls=_Commands,
    add_completion=False,
    no_args_is_help=True,
    help="Train and test agents that couple laser light into a fiber, on the virtual testbed or the table.",
)
config_app = typer.Typer(no_args_is_help=True, help="Show and check configurations.")
app.add_typer(config_app, name="config")
lab_app = typer.Typer(no_args_is_help=True, help="The real optical table: check it, or emulate it on this computer.")
app.add_typer(lab_app, name="lab")
study_app = typer.Typer(
    no_args_is_help=True, help="The paper's studies (and your own): grids of settings × seeds, run and reported."
)
app.add_typer(study_app, name="study")

ConfigOption = Annotated[Path | None, typer.Option("--config", "-c", help="A TOML config file.", exists=False)]
SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", "-s", help="Override a setting: section.key=value (repeatable), e.g. env.p_goal=0.9."),
]


class Policy(StrEnum):
    """The scripted policies of ``rollout``."""

    random = "random"
    hold = "hold"


def _load(config: Path | None, overrides: list[str] | None, seed: int | None = None) -> Config:
    extra = list(overrides or [])
    if seed is not None:
        extra.append(f"seed={seed}")
    return load_config(config, extra)


@config_app.command("show")
def config_show(config: ConfigOption = None, set_: SetOption = None) -> None:
    """Print the resolved configuration (defaults, file and overrides) as TOML."""
    typer.echo(dump_config(_load(config, set_)), nl=False)


@app.command()
def rollout(
    config: ConfigOption = None,
    set_: SetOption = None,
    policy: Annotated[Policy, typer.Option(help="random: uniform actions; hold: no moves.")] = Policy.random,
    episodes: Annotated[int, typer.Option(min=1, help="Number of episodes.")] = 10,
    seed: Annotated[int | None, typer.Option(help="Seed of the run (overrides the config's seed).")] = None,
) -> None:
    """Run episodes with a scripted policy and print one line per episode and a summary."""
    from fibercouple.agents.evaluation import EpisodeRecord, run_episode
    from fibercouple.agents.policies import Agent, HoldAgent, RandomAgent
    from fibercouple.env import make_env

    cfg = _load(config, set_, seed)
    env = make_env(cfg, on_event=_echo_event)
    env.action_space.seed(cfg.seed)
    agent: Agent = RandomAgent() if policy is Policy.random else HoldAgent()
    on_table = cfg.bench.kind == "lab"
    bench = "the table" if on_table else f"noise factor {cfg.testbed.noise_factor} ({cfg.testbed.actuator_model})"
    typer.echo(
        f"rollout: {episodes} episodes, policy {policy.value}, P_goal {cfg.env.p_goal}, P_fail {cfg.env.p_fail}, "
        f"{bench}, seed {cfg.seed}"
    )
    typer.echo(f"{'episode':>7} {'start P':>8} {'end P':>7} {'steps':>5} {'outcome':>9} {'time s':>7} {'reset s':>8}")
    records: list[EpisodeRecord] = []
    try:
        obs, info = env.reset(seed=cfg.seed)
        for episode in range(1, episodes + 1):
            r = run_episode(env, agent, obs, info)
            records.append(r)
            typer.echo(
                f"{episode:>7} {r.start_power:>8.3f} {r.end_power:>7.3f} {r.steps:>5} {r.outcome:>9} "
                f"{r.end_time_s - r.start_time_s:>7.1f} {r.reset_s:>8.1f}"
            )
            if episode < episodes:
                obs, info = env.reset()
    except KeyboardInterrupt:
        # A move in flight was stopped by the bench; the summary covers the episodes that ended.
        typer.echo(
            f"stopped by Ctrl-C after {len(records)} complete episodes" + (", every axis stopped" if on_table else "")
        )
        _rollout_summary(records, on_table)
        raise typer.Exit(130) from None
    finally:
        env.close()
    _rollout_summary(records, on_table)


def _rollout_summary(records: list[Any], on_table: bool) -> None:
    n = len(records)
    if n == 0:
        return
    outcomes = [r.outcome for r in records]
    mean_end_power = np.mean([r.end_power for r in records])
    typer.echo(
        f"summary: {n} episodes, goal {outcomes.count('goal') / n:.0%}, fail {outcomes.count('fail') / n:.0%}, "
        f"truncated {outcomes.count('truncated') / n:.0%}; mean end power {mean_end_power:.3f}; "
        f"median steps {np.median([r.steps for r in records]):.0f}; {'time' if on_table else 'simulated time'} "
        f"{records[-1].end_time_s:.0f} s"
    )


@lab_app.command("emulate")
def lab_emulate(
    config: ConfigOption = None,
    set_: SetOption = None,
    velocity: Annotated[float, typer.Option(help="Controller velocity (steps/s).")] = 10_000.0,
    seed: Annotated[int, typer.Option(help="Seed of the emulated optics.")] = 0,
    fault: Annotated[
        list[str] | None,
        typer.Option(
            help="A fault to rehearse, KIND[@TARGET][:T[+D][xN]] (repeatable): drop, freeze, laser-off, nan, "
            "over-range or vanish, T seconds after the start, for D seconds; e.g. nan@fiber:20+5, vanish:60."
        ),
    ] = None,
) -> None:
    """Run emulated KST101 controllers and PM160 meters on loopback until Ctrl-C, driven by the virtual testbed.

    With a lab config (examples/lab-emulated.toml) they listen on its ports; otherwise on free ones, and the lab
    section to use is printed. --fault rehearses what the table and its meters can do to a run (docs/lab.md).
    """
    import signal
    import time

    import tomli_w

    from fibercouple.bench.emulators import EmulatedLab
    from fibercouple.bench.emulators.faults import FaultSchedule, parse_fault

    cfg = _load(config, set_)
    faults = [parse_fault(text, tuple(cfg.testbed.axis_names)) for text in fault or []]
    lab = EmulatedLab(cfg, velocity_steps_per_s=velocity, ports=cfg.bench.kind == "lab", seed=seed)
    try:
        lab_cfg = lab.start()
    except OSError as err:
        _fail(f"cannot open the emulator ports ({err}); is another emulator running?", code=1)

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)  # a service manager stops it with SIGTERM
    typer.echo("emulated table running (Ctrl-C stops it); the lab section that reaches it:\n")
    typer.echo(tomli_w.dumps({"bench": {"kind": "lab"}, "lab": lab_cfg.model_dump(mode="json", exclude_none=True)}))
    schedule = FaultSchedule(lab, faults, report=typer.echo)
    for planned in faults:
        typer.echo(f"fault planned: {planned.describe()}")
    schedule.start()
    try:
        while True:
            time.sleep(1)
    except KeyboardInterrupt:
        typer.echo("emulated table stopped")
    finally:
        schedule.cancel()
        lab.close()


@lab_app.command("check")
def lab_check(
    config: ConfigOption = None,
    set_: SetOption = None,
    wiggle: Annotated[int, typer.Option(min=1, help="Steps of the wiggle test per axis.")] = 2000,
) -> None:
    """Find every device, compare it with the config, read back its settings and wiggle each axis. Never homes."""
    from fibercouple.bench.lab.check import run_lab_check

    cfg = _load(config, set_)
    try:
        report = run_lab_check(cfg, wiggle, echo=typer.echo)
    except KeyboardInterrupt:
        _fail("lab check stopped by Ctrl-C; the axis in motion was stopped and the devices closed", code=130)
    if not report.ok:
        raise typer.Exit(1)


@contextlib.contextmanager
def _lab_session(config: Path | None, set_: list[str] | None, what: str) -> Iterator[tuple[Config, Any, Any]]:
    """The table's bench and guard for one command; errors and Ctrl-C end it with a sentence, the devices closed."""
    from fibercouple.bench.factory import make_guard
    from fibercouple.bench.lab import open_lab_bench

    cfg = _load(config, set_)
    if cfg.bench.kind != "lab":
        _fail("this command needs a lab configuration (bench.kind = 'lab'; see examples/lab-emulated.toml)")
    bench = open_lab_bench(cfg.lab, on_event=_echo_event)
    try:
        yield cfg, bench, make_guard(cfg, bench)
    except KeyboardInterrupt:
        # The move in flight was stopped by the bench; the procedure then took its axis back to the start.
        _fail(f"{what} stopped by Ctrl-C, nothing written; {_counters(bench)}", code=130)
    finally:
        bench.close()


def _counters(bench: Any) -> str:
    try:
        positions = bench.positions_steps()
    except Exception:  # the reason it cannot be read is already on the screen
        return "the counters could not be read back"
    return "counters now " + ", ".join(f"{n} {int(p)}" for n, p in zip(bench.axis_names, positions, strict=True))


@lab_app.command("scan")
def lab_scan(
    axis: Annotated[str, typer.Option(help="The axis to scan, e.g. m1x.")],
    config: ConfigOption = None,
    set_: SetOption = None,
    range_steps: Annotated[int, typer.Option("--range", min=1, help="Scan width (steps), centred here.")] = 150_000,
    points: Annotated[int, typer.Option(min=4, help="Number of points.")] = 41,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="CSV file to write.")] = None,
) -> None:
    """A 1-D scan of one axis through the peak (the others stay); writes Position, Power as the paper's data."""
    from fibercouple.bench.lab.calibration import scan_axis, write_scan_csv

    with _lab_session(config, set_, "the scan") as (_, bench, guard):
        positions, powers = scan_axis(guard, bench, axis, range_steps, points, echo=typer.echo)
    path = write_scan_csv(output or Path(f"scan_{axis}.csv"), positions, powers)
    typer.echo(f"written: {path}")


@lab_app.command("dead-zone")
def lab_dead_zone(
    axis: Annotated[str, typer.Option(help="The axis to measure, e.g. m1x.")],
    config: ConfigOption = None,
    set_: SetOption = None,
    repeats: Annotated[int, typer.Option(min=1, help="Number of measurements.")] = 100,
    far_steps: Annotated[int, typer.Option(min=1, help="How far to move out first (steps).")] = 20_000,
    min_change: Annotated[float, typer.Option(help="Efficiency change that counts as a response.")] = 0.002,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="CSV file to write.")] = None,
) -> None:
    """The paper's dead-zone procedure (appendix B). Start on the slope of the peak, not on top of it."""
    from fibercouple.bench.lab.calibration import measure_dead_zone, write_dead_zone_csv

    with _lab_session(config, set_, "the dead-zone measurement") as (_, bench, guard):
        zones = measure_dead_zone(guard, bench, axis, repeats, far_steps, min_change=min_change, echo=typer.echo)
    path = write_dead_zone_csv(output or Path(f"dead_zone_{axis}.csv"), zones)
    typer.echo(f"dead zone of {axis}: median {np.median(zones):.0f} steps, max {zones.max()}; written: {path}")


@lab_app.command("find-light")
def lab_find_light(
    config: ConfigOption = None,
    set_: SetOption = None,
    here: Annotated[
        bool, typer.Option("--here", help="Search around the counters as they are, not reset.neutral_steps.")
    ] = False,
    radius: Annotated[
        int | None, typer.Option(min=1, help="Search out to ± this many steps per axis (reset.search_radius_steps).")
    ] = None,
    spacing: Annotated[int | None, typer.Option(min=1, help="Grid spacing (reset.search_spacing_steps).")] = None,
    threshold: Annotated[
        float | None, typer.Option(help="A reading above this is light (reset.search_threshold).")
    ] = None,
) -> None:
    """Find light again after the table was knocked: an expanding square over every axis, then a climb.

    Stops at the first reading above the threshold and climbs, one axis after the other, to
    reset.neutral_below_power; every move passes through the safety guard and stays in its window.
    """
    from fibercouple.env.resets import ResetProcedure

    extra = list(set_ or [])
    for key, value in (("search_radius_steps", radius), ("search_spacing_steps", spacing)):
        if value is not None:
            extra.append(f"reset.{key}={value}")
    if threshold is not None:
        extra.append(f"reset.search_threshold={threshold}")
    with _lab_session(config, extra, "the first-light search") as (cfg, bench, guard):
        procedure = ResetProcedure(cfg.reset, cfg.env.p_min, cfg.n_axes, np.random.default_rng(cfg.seed))
        centre = bench.positions_steps() if here else None
        where = "the counters as they are" if here else f"reset.neutral_steps {procedure.neutral_steps.tolist()}"
        typer.echo(f"find-light: P {guard.read_power():.4f}; searching around {where}")
        report = procedure.find_light(guard, centre, echo=typer.echo)
        counters = bench.positions_steps()
    if report.moves == 0:
        typer.echo(f"light already: P {report.power:.4f} ≥ reset.neutral_below_power; nothing moved")
        return
    typer.echo(
        f"light found: P {report.power:.4f} after {report.moves} moves ({report.duration_s:.0f} s); counters "
        f"{counters.tolist()}. To make them neutral: --set 'reset.neutral_steps={counters.tolist()}'"
    )


def _is_dead_zone_csv(path: Path) -> bool:
    try:
        with path.open() as fh:
            return "Difference start-end" in fh.readline()
    except OSError:
        return False


@app.command()
def calibrate(
    scans: Annotated[list[Path], typer.Argument(help="One scan CSV per axis, in axis order.")],
    dead_zone: Annotated[list[Path] | None, typer.Option("--dead-zone", help="One dead-zone CSV per axis.")] = None,
    axes: Annotated[str, typer.Option(help="Axis names, comma-separated.")] = "m1x,m1y,m2x,m2y",
    amplitude: Annotated[float, typer.Option(help="Peak efficiency of the table.")] = 0.92,
    output: Annotated[Path, typer.Option("-o", "--output", help="TOML file to write.")] = Path("testbed.toml"),
) -> None:
    """Fit a virtual testbed to your table's scans and dead zones; use it with --config to pre-train."""
    import tomli_w

    from fibercouple.config import config_from_dict
    from fibercouple.optics.calibration import calibrate_testbed

    # `--dead-zone A B C` hands only A to the option and B C to the positional list: sort them by their header.
    scan_files = [p for p in scans if not _is_dead_zone_csv(p)]
    dead_zone_files = list(dead_zone or []) + [p for p in scans if _is_dead_zone_csv(p)]
    sections = calibrate_testbed(scan_files, dead_zone_files or None, axes.split(","), amplitude)
    config_from_dict(sections)  # the result must be a valid configuration
    output.write_text(tomli_w.dumps(sections))
    tb = sections["testbed"]
    for name, mu, sigma in zip(tb["axis_names"], tb["centre_steps"], tb["width_steps"], strict=True):  # type: ignore[call-overload]
        typer.echo(f"  {name}: centre {mu:.0f} steps, width {sigma:.0f} steps")
    typer.echo(f"written: {output}; pre-train on it with: fibercouple train --config {output}")


@app.command()
def align(
    config: ConfigOption = None,
    set_: SetOption = None,
    method: Annotated[
        str | None, typer.Option(help="quadratic, separable, hill, spsa, nelder-mead or random (aligner.method).")
    ] = None,
    goal: Annotated[float | None, typer.Option(help="The power to reach (env.p_goal).")] = None,
    state: Annotated[
        Path | None, typer.Option(help="The aligner's learned state: read if it exists, written at the end.")
    ] = None,
    episodes: Annotated[int, typer.Option(min=1, help="Give up after this many episodes.")] = 10,
    seed: Annotated[int | None, typer.Option(help="Seed of the aligner and the testbed.")] = None,
) -> None:
    """Couple now, without any training: a model-based aligner moves the mirrors until the goal is reached."""
    from fibercouple.aligners import make_aligner
    from fibercouple.aligners.session import align_now, load_state, save_state
    from fibercouple.env import make_env

    extra = list(set_ or [])
    if method is not None:
        extra.append(f"aligner.method={method!r}")
    if goal is not None:
        extra.append(f"env.p_goal={goal}")
    cfg = _load(config, extra, seed)
    aligner = make_aligner(cfg, np.random.default_rng(cfg.seed))
    known = state is not None and state.is_file()
    if state is not None and known:
        load_state(aligner, state)
    on_table = cfg.bench.kind == "lab"
    where = "the table" if on_table else f"the testbed (noise factor {cfg.testbed.noise_factor})"
    plural = "" if aligner.episodes == 1 else "s"
    learned = (
        f"state from {state} ({aligner.episodes} episode{plural}, {aligner.moves} moves)" if known else "a fresh state"
    )
    typer.echo(f"align: {aligner.name} on {where}, goal {cfg.env.p_goal:.3f}, seed {cfg.seed}; {learned}")
    env = make_env(cfg, on_event=_echo_event)
    try:
        result = align_now(env, aligner, cfg.env.p_goal, episodes, seed=cfg.seed, echo=typer.echo)
    except KeyboardInterrupt:
        _fail("align stopped by Ctrl-C" + (": every axis was stopped" if on_table else ""), code=130)
    finally:
        env.close()
        if state is not None:
            save_state(aligner, state)
    clock = "s" if on_table else "s on the testbed's clock"
    kept = f"; state saved to {state}" if state is not None else ""
    if result.reached:
        typer.echo(
            f"coupled: P {result.power:.3f} ≥ {cfg.env.p_goal:g} after {result.moves} moves in {result.episodes} "
            f"episode{'s' if result.episodes > 1 else ''} ({result.seconds:.1f} {clock}){kept}"
        )
        return
    typer.echo(
        f"not coupled: P {result.power:.3f} < {cfg.env.p_goal:g} after {result.moves} moves in {result.episodes} "
        f"episodes ({result.seconds:.1f} {clock}){kept}"
    )
    raise typer.Exit(1)


class CompareProtocol(StrEnum):
    """The protocols of ``compare``."""

    until_goal = "until-goal"
    episodes = "episodes"


@app.command("compare")
def compare_command(
    runs: Annotated[list[str] | None, typer.Argument(help="Trained agents: RUN or RUN:STEP (default: newest).")] = None,
    aligners: Annotated[
        str | None, typer.Option(help="Aligners to compare, comma-separated, e.g. hill,separable,quadratic.")
    ] = None,
    protocol: Annotated[
        CompareProtocol, typer.Option(help="until-goal (episodes until the goal) or episodes (one per start).")
    ] = CompareProtocol.until_goal,
    tries: Annotated[int, typer.Option(min=1, help="Starts (until-goal tries, or episodes).")] = 100,
    seed: Annotated[int, typer.Option(help="Seed of the starts: start k is reset(seed=SEED + k).")] = 0,
    out: Annotated[Path | None, typer.Option(help="Folder of the results (default: runs/compare-<time>).")] = None,
    config: ConfigOption = None,
    set_: SetOption = None,
    yes: Annotated[bool, typer.Option("--yes", "-y", help="On the table: do not ask before moving the mirrors.")] = (
        False
    ),
) -> None:
    """Compare trained agents and aligners on identical starts: one table, compare.json, a CSV each and a plot.

    The configuration is the first run's (with --set), or --config when only aligners are compared.
    """
    from datetime import datetime

    from fibercouple.store.run_dir import RunDir
    from fibercouple.studies import agent_contender, aligner_contender, compare

    runs = list(runs or [])
    if runs and config is not None:
        _fail("--config applies when only aligners are compared; a run brings its own (change it with --set)")
    if runs:
        from fibercouple.agents.transfer import parse_init_from

        cfg = RunDir.open(parse_init_from(runs[0])[0]).config(list(set_ or []))
    else:
        cfg = _load(config, set_)
    names = [n.strip() for n in (aligners or "").split(",") if n.strip()]
    contenders = [agent_contender(r) for r in runs] + [aligner_contender(n, cfg, cfg.seed) for n in names]
    if cfg.bench.kind == "lab" and not yes:
        typer.confirm(
            f"compare moves the mirrors of the table for {len(contenders)} × {tries} tries; go on?", abort=True
        )
    folder = out or Path("runs") / f"compare-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    try:
        result = compare(
            cfg,
            contenders,
            folder,
            protocol=protocol.value,
            tries=tries,
            seed=seed,
            on_event=_echo_event,
            progress=typer.echo,
        )
    except KeyboardInterrupt:
        _fail("compare stopped by Ctrl-C before it ended; a move in flight was stopped", code=130)
    typer.echo(result.table)
    typer.echo("written: " + ", ".join(str(f) for f in result.files))


class Protocol(StrEnum):
    """The evaluation protocols of ``evaluate``."""

    episodes = "episodes"
    until_goal = "until-goal"
    shift = "shift"


@app.command()
def train(
    config: ConfigOption = None,
    set_: SetOption = None,
    run_dir: Annotated[Path | None, typer.Option(help="Run folder (default: runs/<algo>-<time>).")] = None,
    algo: Annotated[str | None, typer.Option(help="sac, tqc, crossq, td3, ddpg, ppo or a2c.")] = None,
    steps: Annotated[int | None, typer.Option(min=1, help="Total training steps (train.total_steps).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of the run.")] = None,
    resume: Annotated[
        Path | None, typer.Option(help="Continue the run in this folder from its last checkpoint.")
    ] = None,
    init_from: Annotated[str | None, typer.Option(help="Start from the model of another run: RUN or RUN:STEP.")] = None,
    init_replay: Annotated[bool, typer.Option(help="With --init-from: also take its replay buffer.")] = False,
    demos: Annotated[
        str | None,
        typer.Option(
            help="First fill the replay buffer: NAME:EPISODES of an aligner, or RUN, another run's transitions."
        ),
    ] = None,
) -> None:
    """Train an agent; checkpoints let it continue after Ctrl-C or a crash (--resume)."""
    from fibercouple.agents.train import train as run_training
    from fibercouple.store.run_dir import RunDir

    extra = list(set_ or [])
    if algo is not None:
        extra.append(f"agent.algo={algo!r}")
    if steps is not None:
        extra.append(f"train.total_steps={steps}")
    if resume is not None:
        if config is not None or set_ or algo is not None or seed is not None or init_from is not None or demos:
            _fail(
                "--resume continues a run with its own saved settings (its demonstrations too); only --steps may change"
            )
        cfg = RunDir.open(resume).config(extra)
        result = run_training(cfg, resume, resume=True)
    else:
        from fibercouple.aligners import make_aligner

        cfg = _load(config, extra, seed)
        result = run_training(
            cfg,
            run_dir,
            init_from=init_from,
            init_replay=init_replay,
            demos=_demonstrations(demos, cfg),
            aligners=lambda name: make_aligner(cfg, np.random.default_rng(cfg.seed), name),
        )
    if not result.interrupted:
        typer.echo(
            f"done: {result.steps} steps in {result.run_dir}; evaluate with: fibercouple evaluate {result.run_dir}"
        )
    else:
        raise typer.Exit(130)


@app.command()
def evaluate(
    run: Annotated[Path, typer.Argument(help="The run folder.")],
    protocol: Annotated[Protocol, typer.Option(help="episodes, until-goal (the paper's lab test) or shift.")] = (
        Protocol.until_goal
    ),
    step: Annotated[int | None, typer.Option(help="Checkpoint step (default: the latest).")] = None,
    tries: Annotated[int, typer.Option(min=1, help="until-goal: number of tries.")] = 100,
    episodes: Annotated[int, typer.Option(min=1, help="episodes/shift: episodes (per k for shift).")] = 100,
    stochastic: Annotated[bool, typer.Option(help="Sample actions instead of the deterministic policy.")] = False,
    seed: Annotated[int | None, typer.Option(help="Seed of the evaluation env.")] = None,
    set_: SetOption = None,
) -> None:
    """Test a trained agent with one of the paper's protocols; results go to RUN/evaluations/."""
    from fibercouple.agents.reports import evaluate_run

    try:
        report = evaluate_run(
            run,
            protocol.value,
            step=step,
            tries=tries,
            episodes=episodes,
            deterministic=not stochastic,
            seed=seed,
            overrides=list(set_ or []),
            on_event=_echo_event,
        )
    except KeyboardInterrupt:
        _fail("stopped by Ctrl-C before the evaluation ended; nothing was written (a move in flight was stopped)", 130)
    typer.echo(report.table)
    typer.echo("written: " + ", ".join(str(f) for f in report.files))


@app.command("guard")
def guard_command(
    run: Annotated[
        str | None, typer.Argument(help="Re-couple with the agent of this run: RUN or RUN:STEP (or use --aligner).")
    ] = None,
    aligner: Annotated[
        str | None, typer.Option(help="Re-couple with this aligner instead: quadratic, separable, hill, …")
    ] = None,
    config: ConfigOption = None,
    set_: SetOption = None,
    threshold: Annotated[
        float | None, typer.Option(help="Re-couple when the power falls below this (default: the goal − 0.05).")
    ] = None,
    recouple_goal: Annotated[
        float | None, typer.Option(help="A re-coupling ends above this power (default: env.p_goal).")
    ] = None,
    period: Annotated[str, typer.Option(help="Time between two readings, e.g. 10s or 1m.")] = "10s",
    duration: Annotated[str | None, typer.Option(help="How long to hold, e.g. 24h (default: until Ctrl-C).")] = None,
    max_episodes: Annotated[int, typer.Option(min=1, help="Episodes per re-coupling before it waits.")] = 10,
    out: Annotated[
        Path | None, typer.Option(help="Folder for the log and the plot (default: runs/guard-<time>).")
    ] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of the testbed and the aligner.")] = None,
) -> None:
    """Hold the coupling: read the power every period and re-couple with an agent or an aligner when it drops.

    Everything goes to a folder: guard.sqlite (readings, re-couplings, events), power.png and summary.json. On the
    virtual testbed time is simulated, so a day of drift takes seconds. Ctrl-C stops the motors at once.
    """
    import time

    from fibercouple.env import make_env
    from fibercouple.holding.session import EventRelay, HoldSettings, hold_coupling, parse_duration

    if (run is None) == (aligner is None):
        _fail("guard needs one coupler: a run (RUN or RUN:STEP) or --aligner NAME")
    extra = list(set_ or [])
    if seed is not None:
        extra.append(f"seed={seed}")
    coupler: Any
    if run is not None:
        from fibercouple.agents.policies import ModelAgent
        from fibercouple.agents.train import load_model
        from fibercouple.agents.transfer import parse_init_from
        from fibercouple.store.run_dir import RunDir

        path, step = parse_init_from(run)
        run_dir = RunDir.open(path)
        cfg = load_config(config, extra) if config is not None else run_dir.config(extra)
        model, step = load_model(run_dir, step)
        coupler, name = ModelAgent(model), f"{path.name}:{step}"
    else:
        from fibercouple.aligners import make_aligner

        cfg = _load(config, extra)
        coupler = make_aligner(cfg, np.random.default_rng(cfg.seed), aligner)
        name = str(aligner)
    goal = cfg.env.p_goal if recouple_goal is None else recouple_goal
    settings = HoldSettings(
        threshold=goal - 0.05 if threshold is None else threshold,
        recouple_goal=goal,
        period_s=parse_duration(period, "--period"),
        duration_s=None if duration is None else parse_duration(duration),
        max_episodes=max_episodes,
    )
    folder = out or Path("runs") / f"guard-{time.strftime('%Y%m%d-%H%M%S')}"
    events = EventRelay(echo=typer.echo)
    env = make_env(cfg, on_event=events)
    if run is not None and env.observation_space != model.observation_space:
        env.close()
        _fail(
            f"the agent of {run} observes {model.observation_space.shape}, this configuration gives "
            f"{env.observation_space.shape}: hold with the run's own [env] section"
        )
    where = "the table" if cfg.bench.kind == "lab" else "the testbed (simulated time)"
    typer.echo(
        f"guard: {name} on {where}; threshold {settings.threshold:g}, goal {settings.recouple_goal:g}, a reading "
        f"every {settings.period_s:g} s; writing {folder}"
    )
    try:
        summary = hold_coupling(env, coupler, settings, folder, name=name, seed=cfg.seed, events=events)
    finally:
        env.close()
    typer.echo("written: " + ", ".join(summary.files))
    if summary.stopped_by == "ctrl-c":
        raise typer.Exit(130)


class Scale(StrEnum):
    """How much of a study to run."""

    full = "full"
    reduced = "reduced"
    smoke = "smoke"


class Executor(StrEnum):
    """Where the runs of a study run."""

    local = "local"
    ray = "ray"


@study_app.command("list")
def study_list() -> None:
    """The studies shipped with fibercouple, with their runs at each scale."""
    from fibercouple.studies.spec import catalog_names, load_study, plan_runs

    for name in catalog_names():
        spec = load_study(name)
        counts = "/".join(str(len(plan_runs(spec, scale).runs)) for scale in ("full", "reduced", "smoke"))
        typer.echo(f"{name:<28} {counts:>11} runs  {spec.title}")
    typer.echo("(runs at the full / reduced / smoke scale; `fibercouple study show NAME` for the details)")


@study_app.command("show")
def study_show(
    study: Annotated[str, typer.Argument(help="A shipped study's name or a study TOML file.")],
    scale: Annotated[Scale, typer.Option(help="full, reduced or smoke.")] = Scale.full,
    set_: SetOption = None,
) -> None:
    """What a study varies and fixes, where it differs from the authors' code, and its runs at a scale."""
    from fibercouple.studies.report import describe_study

    typer.echo(describe_study(study, scale.value, list(set_ or [])))


@study_app.command("run")
def study_run(
    study: Annotated[str, typer.Argument(help="A shipped study's name or a study TOML file.")],
    scale: Annotated[Scale, typer.Option(help="full (the paper's), reduced or smoke.")] = Scale.full,
    executor: Annotated[Executor, typer.Option(help="local (a process pool) or ray.")] = Executor.local,
    jobs: Annotated[int | None, typer.Option(min=1, help="Runs at a time (default: the cores).")] = None,
    out: Annotated[Path | None, typer.Option(help="The study folder (default: studies/<name>-<scale>).")] = None,
    set_: SetOption = None,
    report: Annotated[bool, typer.Option(help="Write the report when every run is done.")] = True,
) -> None:
    """Run every run of a study that is not done yet (again on the same folder: finish or resume it)."""
    from fibercouple.studies.runner import open_study, run_study
    from fibercouple.studies.spec import load_study

    name = load_study(study).name
    folder = out or Path("studies") / f"{name}-{scale.value}"
    scaled = open_study(study, folder, scale.value, list(set_ or []))
    result = run_study(scaled, folder, executor.value, jobs, echo=typer.echo)
    typer.echo(
        f"{len(result.done)} runs done now, {len(result.skipped)} before, {len(result.failed)} failed, "
        f"{len(result.interrupted)} interrupted, {len(result.not_started)} not started; {result.wall_s / 60:.1f} min"
    )
    if result.interrupted or result.not_started:
        raise typer.Exit(130)
    if result.elsewhere:
        typer.echo(f"{len(result.elsewhere)} runs are being trained by another process; report when they are done")
    elif report and not result.failed:
        from fibercouple.studies.report import write_report

        written = write_report(folder)
        typer.echo(f"report: {written.markdown}")
    if result.failed:
        _fail(f"{len(result.failed)} runs failed: {', '.join(result.failed)}; `fibercouple study status {folder}`", 1)


@study_app.command("status")
def study_status(folder: Annotated[Path, typer.Argument(help="The study folder.")]) -> None:
    """Each run of a study folder: done, running, interrupted, failed or pending, and its steps."""
    from fibercouple.studies.runner import status_table

    typer.echo(status_table(folder))


@study_app.command("report")
def study_report(
    folder: Annotated[Path, typer.Argument(help="The study folder.")],
    reps: Annotated[int, typer.Option(min=100, help="Bootstrap resamples of the IQM's confidence intervals.")] = 5000,
) -> None:
    """Tables and figures of a study folder (the paper's metric, IQM with 95 % CIs, p_goal, until-goal) in report.md."""
    from fibercouple.studies.report import write_report

    written = write_report(folder, reps=reps)
    typer.echo(written.table)
    typer.echo("written: " + ", ".join(str(f) for f in written.files))


@app.command()
def plot(
    paths: Annotated[list[Path], typer.Argument(help="Run folders or study folders.")],
    out: Annotated[Path, typer.Option(help="The PNG to write.")] = Path("learning-curves.png"),
) -> None:
    """Learning curves in the paper's metric (normalised return, ewm-smoothed, ± 2σ over seeds) of runs or studies."""
    from fibercouple.studies.report import plot_paths

    typer.echo(f"written: {plot_paths(paths, out)}")


def _demonstrations(spec: str | None, cfg: Config) -> Any:
    """``--demos NAME:EPISODES`` (that many episodes of the aligner NAME, seeded from the run's seed) or ``RUN``."""
    if spec is None:
        return None
    from fibercouple.agents.demonstrations import Demonstrations
    from fibercouple.aligners import make_aligner

    if Path(spec).is_dir():
        from fibercouple.agents.demonstrations import RecordedDemonstrations

        return RecordedDemonstrations(Path(spec))
    name, sep, count = spec.rpartition(":")
    if not sep or not count.isdigit() or int(count) < 1:
        raise ConfigError(f"--demos {spec!r}: expected NAME:EPISODES (e.g. quadratic:20) or a run folder")
    return Demonstrations(make_aligner(cfg, np.random.default_rng(cfg.seed), name), int(count), name)


def _echo_event(kind: str, message: str) -> None:
    """Show a bench event (a laser pause or resume, a retry, a failed stop) as it happens."""
    typer.echo(message)


def _fail(message: str, code: int = 2) -> NoReturn:
    """Print ``message`` as one line on standard error and end the command with exit status ``code``."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def main() -> None:
    """The ``fibercouple`` command."""
    # Typer turns a Ctrl-C that no command handled into exit status 130; the commands that move say what they left.
    app()


if __name__ == "__main__":
    main()
