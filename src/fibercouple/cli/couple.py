"""Commands that couple without training: ``rollout`` (scripted policies), ``align`` and ``hold``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer

from fibercouple.cli.common import (
    AlertAfterOption,
    AlertOption,
    ConfigOption,
    GoalOption,
    MaxEpisodesOption,
    SeedOption,
    SetOption,
    StrictOption,
    alerter,
    echo_event,
    fail,
    overrides,
    settings,
    stopped_by,
)

LogFolderOption = Annotated[
    Path | None,
    typer.Option(
        "--out",
        help="Log every step and episode to DIR/steps.sqlite (as training does) and the configuration beside it.",
        metavar="DIR",
    ),
]


def _logged_env(cfg: Any, out: Path | None, source: str) -> Any:
    """The env of ``cfg``, its steps, episodes and bench events logged to ``out`` as training logs them (if given)."""
    from fibercouple.env import make_env
    from fibercouple.events import EventFanOut

    relay = EventFanOut(echo_event)
    env = make_env(cfg, on_event=relay)
    if out is None:
        return env
    from fibercouple.env.fiber_env import fiber_env
    from fibercouple.store.logged_env import StepLogEnv

    logged = StepLogEnv(env, out, cfg, source, fiber_env(env).max_return)
    relay.add(logged.event, first=True)  # logged before it is shown
    return logged


def rollout(
    config: ConfigOption = None,
    set_: SetOption = None,
    policy: Annotated[str, typer.Option(help="random: uniform actions; hold: no moves.", metavar="random|hold")] = (
        "random"
    ),
    episodes: Annotated[int, typer.Option(min=1, help="Number of episodes.", metavar="N")] = 10,
    goal: GoalOption = None,
    seed: SeedOption = None,
    out: LogFolderOption = None,
) -> None:
    """Run episodes with a scripted policy and print one line per episode and a summary."""
    from fibercouple.episodes import SCRIPTED, EpisodeRecord, run_episodes

    if policy not in SCRIPTED:
        fail(f"--policy {policy!r}: expected one of {', '.join(SCRIPTED)}")
    cfg = settings(config, set_, {"env.p_goal": goal, "seed": seed})
    on_table = cfg.bench.kind == "lab"
    bench = "the table" if on_table else f"noise factor {cfg.testbed.noise_factor} ({cfg.testbed.actuator_model})"

    def show(episode: int, r: EpisodeRecord) -> None:
        typer.echo(
            f"{episode:>7} {r.start_power:>8.3f} {r.end_power:>7.3f} {r.steps:>5} {r.outcome:>9} "
            f"{r.end_time_s - r.start_time_s:>7.1f} {r.reset_s:>8.1f}"
        )

    records: list[EpisodeRecord] = []
    env = _logged_env(cfg, out, f"rollout:{policy}")
    try:  # from the first line on, a stop ends with the summary of the episodes that ended
        env.action_space.seed(cfg.seed)
        typer.echo(
            f"rollout: {episodes} episodes, policy {policy}, P_goal {cfg.env.p_goal}, P_fail {cfg.env.p_fail}, "
            f"{bench}, seed {cfg.seed}"
        )
        typer.echo(
            f"{'episode':>7} {'start P':>8} {'end P':>7} {'steps':>5} {'outcome':>9} {'time s':>7} {'reset s':>8}"
        )
        run_episodes(env, SCRIPTED[policy](), episodes, seed=cfg.seed, on_episode=show, records=records)
    except KeyboardInterrupt:
        # A move in flight was stopped by the bench; the summary covers the episodes that ended.
        typer.echo(
            f"stopped by {stopped_by()} after {len(records)} complete episodes"
            + (", every axis stopped" if on_table else "")
        )
        _rollout_summary(records, on_table)
        raise typer.Exit(130) from None
    finally:
        env.close()
    _rollout_summary(records, on_table)


def _rollout_summary(records: list[Any], on_table: bool) -> None:
    from fibercouple.episodes import summarize_episodes

    if not records:
        return
    s = summarize_episodes(records)
    typer.echo(
        f"summary: {s['episodes']} episodes, goal {s['goal']:.0%}, fail {s['fail']:.0%}, "
        f"truncated {s['truncated']:.0%}; mean end power {s['mean_end_power']:.3f}; "
        f"median steps {s['median_steps']:.0f}; {'time' if on_table else 'simulated time'} {s['end_time_s']:.0f} s"
    )


def align(
    config: ConfigOption = None,
    set_: SetOption = None,
    aligner: Annotated[
        str | None,
        typer.Option(
            "--aligner",
            help="quadratic, separable, hill, spsa, nelder-mead or random (aligner.method).",
            metavar="NAME",
        ),
    ] = None,
    goal: GoalOption = None,
    state: Annotated[
        Path | None,
        typer.Option(help="The aligner's learned state: read if it exists, written at the end.", metavar="FILE"),
    ] = None,
    max_episodes: MaxEpisodesOption = 10,
    seed: SeedOption = None,
    out: LogFolderOption = None,
    from_reset: Annotated[
        bool,
        typer.Option(
            "--from-reset",
            help="Start with the paper's reset (away from the optimum, to a known start) instead of where the "
            "mirrors are.",
        ),
    ] = False,
) -> None:
    """Couple now, without any training: a model-based aligner moves the mirrors until the goal is reached.

    It starts where the mirrors are: nothing moves before the aligner's first move, and a table already at the goal
    is reported coupled after 0 moves. With --from-reset (or where the power is below reset.neutral_below_power) the
    paper's reset runs first. An episode that ends below the goal is followed by the paper's reset and another, up to
    --max-episodes.
    """
    import numpy as np

    from fibercouple.aligners import make_aligner
    from fibercouple.aligners.align import align_now, check_state_path, load_state, save_state

    cfg = settings(config, set_, {"aligner.method": aligner, "env.p_goal": goal, "seed": seed})
    if state is not None:
        check_state_path(state)  # the learned state must be kept: refused before anything moves
    policy = make_aligner(cfg, np.random.default_rng(cfg.seed))
    known = state is not None and state.is_file()
    if state is not None and known:
        load_state(policy, state)
    on_table = cfg.bench.kind == "lab"
    where = "the table" if on_table else f"the testbed (noise factor {cfg.testbed.noise_factor})"
    plural = "" if policy.episodes == 1 else "s"
    learned = (
        f"state from {state} ({policy.episodes} episode{plural}, {policy.moves} moves)" if known else "a fresh state"
    )
    start = "after the paper's reset" if from_reset else "from where the mirrors are"
    typer.echo(f"align: {policy.name} on {where}, goal {cfg.env.p_goal:.3f}, seed {cfg.seed}; {learned}; {start}")
    env = _logged_env(cfg, out, f"align:{policy.name}")
    try:
        result = align_now(
            env, policy, cfg.env.p_goal, max_episodes, seed=cfg.seed, echo=typer.echo, from_reset=from_reset
        )
    except KeyboardInterrupt:
        fail(f"align stopped by {stopped_by()}" + (": every axis was stopped" if on_table else ""), code=130)
    finally:
        env.close()
        if state is not None:
            try:
                save_state(policy, state)
            except OSError as err:  # checked at the start; the disk can still fill since
                fail(f"--state {state}: the aligner's state could not be written ({err.strerror or err})")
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


def hold(
    run: Annotated[
        str | None,
        typer.Argument(help="Re-couple with the agent of this run: RUN or RUN:STEP (or use --aligner).", metavar="RUN"),
    ] = None,
    aligner: Annotated[
        str | None,
        typer.Option(help="Re-couple with this aligner instead: quadratic, separable, hill, …", metavar="NAME"),
    ] = None,
    config: ConfigOption = None,
    set_: SetOption = None,
    threshold: Annotated[
        float | None,
        typer.Option(help="Re-couple when the power falls below this (default: the goal − 0.05).", metavar="P"),
    ] = None,
    goal: Annotated[
        float | None, typer.Option(help="A re-coupling ends above this power (env.p_goal).", metavar="P")
    ] = None,
    period: Annotated[str, typer.Option(help="Time between two readings, e.g. 10s or 1m.", metavar="TIME")] = "10s",
    duration: Annotated[
        str | None, typer.Option(help="How long to hold, e.g. 24h (default: until Ctrl-C).", metavar="TIME")
    ] = None,
    max_episodes: Annotated[
        int, typer.Option(min=1, help="Episodes per re-coupling before it waits.", metavar="N")
    ] = 10,
    travel_warning: Annotated[
        str,
        typer.Option(help="Warn when an axis' travel runs out within this at the drift's rate.", metavar="TIME"),
    ] = "24h",
    travel_low_share: Annotated[
        float, typer.Option(help="Warn when an axis has less than this share of its window left.", metavar="SHARE")
    ] = 0.1,
    out: Annotated[
        Path | None, typer.Option(help="Folder for the log and the plot (default: runs/hold-<time>).", metavar="DIR")
    ] = None,
    seed: SeedOption = None,
    strict: StrictOption = False,
    alert: AlertOption = None,
    alert_after: AlertAfterOption = None,
) -> None:
    """Hold the coupling: read the power every period and re-couple with an agent or an aligner when it drops.

    Everything goes to a folder: hold.sqlite (readings, counters, re-couplings, events), status.json (what it does
    now), power.png, settings.json and summary.json (`fibercouple serve` shows it live). The status line shows the
    travel left on the tightest axis; a warning comes when it runs short, and the hold ends with a sentence when an
    axis reaches its safety window. On the virtual testbed time is simulated, so a day of drift takes
    seconds. Ctrl-C stops the motors at once.
    """
    from fibercouple.agents.sources import load_agent_under_test, load_aligner
    from fibercouple.env import make_env
    from fibercouple.episodes import Policy
    from fibercouple.events import EventFanOut
    from fibercouple.holding.session import HoldSettings, hold_coupling, parse_duration

    if (run is None) == (aligner is None):
        fail("hold needs one policy: a run (RUN or RUN:STEP) or --aligner NAME")
    # --goal is env.p_goal, as everywhere: a goal the testbed cannot reach is refused as align refuses it.
    extra = overrides(set_, {"env.p_goal": goal, "seed": seed})
    policy: Policy
    if run is not None:  # where the agent holds is the test's, how it was trained is the run's
        agent, cfg = load_agent_under_test(run, config, extra, strict=strict)
        for note in agent.notes:
            typer.echo(f"warning: {note}")
        policy = agent
    else:
        cfg = settings(config, extra)
        policy = load_aligner(str(aligner), cfg)
    recouple_goal = cfg.env.p_goal
    hold_settings = HoldSettings(
        threshold=recouple_goal - 0.05 if threshold is None else threshold,
        recouple_goal=recouple_goal,
        period_s=parse_duration(period, "--period"),
        duration_s=None if duration is None else parse_duration(duration),
        max_episodes=max_episodes,
        travel_warning_s=parse_duration(travel_warning, "--travel-warning"),
        travel_low_share=travel_low_share,
    )
    folder = out or Path("runs") / f"hold-{time.strftime('%Y%m%d-%H%M%S')}"
    alerts = alerter(alert, alert_after, f"hold {folder}")
    events = EventFanOut(lambda kind, message: typer.echo(message))
    env = make_env(cfg, on_event=events)
    misfit = policy.fits(env)
    if misfit is not None:
        env.close()
        fail(f"{misfit}: hold with the run's own [env] section")
    where = "the table" if cfg.bench.kind == "lab" else "the testbed (simulated time)"
    typer.echo(
        f"hold: {policy.name} on {where}; threshold {hold_settings.threshold:g}, goal {hold_settings.recouple_goal:g}, "
        f"a reading every {hold_settings.period_s:g} s; writing {folder}"
    )
    try:
        summary = hold_coupling(env, policy, hold_settings, folder, seed=cfg.seed, events=events, alerter=alerts)
    finally:
        env.close()
    typer.echo("written: " + ", ".join(summary.files))
    if summary.stopped_by in ("ctrl-c", "sigterm"):
        raise typer.Exit(130)
