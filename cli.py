"""The ``sgcrl-mini`` command line: a thin layer over ``training``, ``analysis`` and ``tasks``; the live view is
``display.py``.

JAX is imported inside the commands that train, so ``--help`` and ``tasks`` answer at once. Every mistake on
the command line gets one line on stderr that names the problem and the allowed values, and exit code 2.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Optional

import typer
from rich.table import Table

import tasks
from config import CHOICES, ENTROPY_MODES, PRESETS, Config, make_config
from display import Display, console, progress_of_dir, progress_of_loop


class App(typer.Typer):
    """A Typer app whose usage errors are one plain line (``error: ...``) with exit code 2."""

    def __call__(self, *args, **kwargs):
        try:
            code = super().__call__(*args, standalone_mode=False, **kwargs)
        except typer.Abort:
            print("aborted", file=sys.stderr)
            sys.exit(130)
        except Exception as error:
            # Click's usage errors (vendored inside newer Typer releases) carry format_message and exit_code 2.
            if getattr(error, "exit_code", None) != 2 or not hasattr(error, "format_message"):
                raise
            if type(error).__name__ == "NoArgsIsHelpError":  # a bare `sgcrl-mini`: the help, not an error
                print(error.format_message())
                sys.exit(0)
            print(f"error: {error.format_message()}", file=sys.stderr)
            sys.exit(2)
        sys.exit(code if isinstance(code, int) else 0)


app = App(help="Single-goal contrastive RL: explore from one hard goal, no reward, no curriculum.",
          add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, rich_markup_mode=None)


def config_flag(name: str) -> str:
    """The command line's name of a ``Config`` field: ``batch_size`` -> ``--batch-size``, ``env_steps`` ->
    ``--steps``."""
    return "--steps" if name == "env_steps" else "--" + name.replace("_", "-")


def as_flags(message: str) -> str:
    """A config error in the words of the command line: ``batch_size`` -> ``--batch-size``, ``env_steps`` ->
    ``--steps``, and a leading ``explore must be`` -> ``--explore must be``."""
    import re

    fields = {f.name for f in dataclasses.fields(Config)}
    message = re.sub(r"^([a-z]+) must be", lambda m: f"{config_flag(m.group(1))} must be", message)
    return re.sub(r"(?<![-\w])([a-z]+(?:_[a-z]+)+)\b",
                  lambda m: config_flag(m.group(1)) if m.group(1) in fields else m.group(1), message)


def shown(value: Any) -> str:
    return ",".join(map(str, value)) if isinstance(value, tuple) else str(value)


def config_options(exclude: tuple[str, ...] = ("task", "seed")):
    """Give a command one option per ``Config`` field (but ``exclude``), in place of its ``overrides``
    parameter: named by :func:`config_flag`, typed by the field, documented by its help string with the allowed
    values and each preset's value. The command receives them as the dict ``overrides``, None where not given,
    hidden sizes parsed. ``Config`` is the one source of truth for names, defaults and help."""
    import inspect
    import typing

    types = typing.get_type_hints(Config)
    names = [f.name for f in dataclasses.fields(Config) if f.name not in exclude]

    def option(name: str) -> inspect.Parameter:
        by_preset = {preset: shown(getattr(make_config(preset), name)) for preset in PRESETS}
        values = set(by_preset.values())
        default = (f"[default: {values.pop()}]" if len(values) == 1
                   else "[" + "; ".join(f"{preset} preset: {v}" for preset, v in by_preset.items()) + "]")
        kind = {int: int, float: float, bool: bool}.get(types[name], str)
        flag = config_flag(name) + (f"/--no-{config_flag(name)[2:]}" if kind is bool else "")
        metavar = "|".join(CHOICES[name]) if name in CHOICES else "SIZES" if name == "hidden" else None
        info = typer.Option(None, flag, help=f"{Config.help(name)} {default}",
                            metavar=metavar, show_default=False, rich_help_panel="Settings (saved in config.json)")
        return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=info, annotation=Optional[kind])

    def decorate(command):
        own = list(inspect.signature(command, eval_str=True).parameters.values())
        at = next(i for i, p in enumerate(own) if p.name == "overrides")
        params = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own]
        params[at:at + 1] = [option(name) for name in names]

        def command_with_options(**kwargs):
            overrides = {name: kwargs.pop(name) for name in names}
            if "hidden" in overrides:
                overrides["hidden"] = parse_hidden(overrides["hidden"])
            return command(**kwargs, overrides=overrides)

        command_with_options.__name__, command_with_options.__doc__ = command.__name__, command.__doc__
        command_with_options.__signature__ = inspect.Signature(params)
        command_with_options.__annotations__ = {p.name: p.annotation for p in params}
        return command_with_options

    return decorate


def fail(message: str) -> None:
    """Print one error line, in the command line's words, and exit with code 2."""
    print(f"error: {as_flags(message)}", file=sys.stderr)
    raise typer.Exit(2)


def show_version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        print(f"sgcrl-mini {version('sgcrl-mini')}")
        raise typer.Exit()


@app.callback()
def main(version: bool = typer.Option(False, "--version", callback=show_version, is_eager=True,
                                      help="Print the version and exit.")) -> None:
    """Single-goal contrastive RL: explore from one hard goal, no reward, no curriculum."""


def check_budget(config, done: int = 0, budget: Optional[int] = None) -> None:
    """Refuse a step budget that would train nothing: below the warm-up, or below what a resumed run has done
    (``done``; a run's last round may pass its own ``budget``, which then stays allowed)."""
    if config.env_steps < config.warmup_steps:
        raise ValueError(f"--steps ({config.env_steps:,}) is below --warmup-steps ({config.warmup_steps:,}): the run "
                         "would end before its first update")
    if config.env_steps < (done if budget is None else min(done, budget)):
        raise ValueError(f"--steps ({config.env_steps:,}) is below the {done:,} env steps the run has done; give a "
                         "larger budget, or leave --steps out to keep the run's own")


def finished_already(run_dirs: list[Path], config) -> bool:
    """Whether a resume would train nothing: every run has written its summary at or past the budget."""
    import rundir

    summaries = [run_dir / "summary.json" for run_dir in run_dirs]
    return all(path.exists() and rundir.read_json(path).get("finished") for path in summaries) and \
        all(steps_done(run_dir) >= config.env_steps for run_dir in run_dirs)


@app.command("tasks")
def list_tasks() -> None:
    """List the tasks: dimensions, episode length and the single goal s*."""
    table = Table(title="sgcrl-mini tasks")
    for column in ("name", "obs/goal/action dims", "T", "start", "single goal s*"):
        table.add_column(column, no_wrap=column != "single goal s*")  # the long goals wrap on a narrow screen
    for task in tasks.TASKS.values():
        dims = f"{task.obs_dim}/{task.goal_dim}/{task.action_dim}"
        table.add_row(task.name, dims, str(task.episode_length), str(task.start), str(task.goal))
    console.print(table)
    for task in tasks.TASKS.values():
        console.print(f"[bold]{task.name}[/]: {task.description}")


def default_run_dir(task: str, preset: str, explore: str, seeds: str) -> Path:
    """``runs/TASK-PRESET[-multi]-seedN`` (or ``-seedsA-B`` for a group), or the first ``-2``, ``-3``, ... that
    does not exist yet."""
    stem = f"{task}-{preset}" + ("" if explore == "single" else f"-{explore}") + f"-{seeds}"
    candidate, n = Path("runs") / stem, 2
    while candidate.exists():
        candidate, n = Path("runs") / f"{stem}-{n}", n + 1
    return candidate


def parse_hidden(text: Optional[str]) -> Optional[tuple[int, ...]]:
    if text is None:
        return None
    try:
        sizes = tuple(int(part) for part in text.split(","))
    except ValueError:
        fail(f"--hidden must be comma-separated positive integers such as 256,256; got {text!r}")
    if not sizes or min(sizes) <= 0:
        fail(f"--hidden must be comma-separated positive integers such as 256,256; got {text!r}")
    return sizes


def parse_seed_list(text: str) -> list[int]:
    import launch

    try:
        return launch.parse_seeds(text)
    except ValueError as error:
        fail(str(error))


def in_this_process(backend: str, workers: int, num_jobs: int) -> bool:
    """Groups run one after another in this process with the local backend and one worker or one group left."""
    return backend == "local" and (workers == 1 or num_jobs <= 1)


def check_parallel(jobs: Optional[int], backend: str) -> int:
    """The number of worker processes (default: one per core) and a known backend."""
    if backend not in ("local", "ray"):
        fail(f"--backend must be one of local, ray; got {backend!r}")
    if jobs is not None and jobs < 1:
        fail(f"--jobs must be a positive integer; got {jobs}")
    return jobs or os.cpu_count() or 1


@app.command()
@config_options()
def train(
    task: Optional[str] = typer.Argument(None, metavar="TASK",
                                         help=f"Task to train on: {', '.join(tasks.TASKS)}. With --resume, "
                                                    "the run's own if left out.", show_default=False),
    preset: Optional[str] = typer.Option(None, metavar="|".join(PRESETS),
                                         help="'default' (fast on a CPU) or 'paper' (tab:hyperparameters "
                                              "exactly); the options below override it. [default: default]"),
    seed: Optional[int] = typer.Option(None, min=0, help="Seed of everything. [default: 0]"),
    seeds: Optional[str] = typer.Option(None, help="Train several seeds together, e.g. 0-9 or 3,5,8: each "
                                                   "writes OUT/seedN."),
    overrides: dict = None,
    group_size: Optional[int] = typer.Option(None, min=1, help="Seeds batched into one program (point mazes). "
                                                               "[all on a GPU; on a CPU seeds/jobs, at most 5]"),
    jobs: Optional[int] = typer.Option(None, min=1, help="Worker processes for the groups. [number of cores]"),
    backend: str = typer.Option("local", metavar="local|ray",
                                help="Where groups run: 'local' processes or 'ray' tasks."),
    out: Optional[Path] = typer.Option(None, help="Run directory. [runs/TASK-PRESET[-multi]-seedN]"),
    force: bool = typer.Option(False, "--force", help="Overwrite the run directory if it exists."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint "
                                                        "(--steps may raise its budget)."),
) -> None:
    """Train SGCRL on TASK and write a run directory (config, metrics, episodes, checkpoint, summary).

    Ctrl-C stops at the end of the current round of episodes, writes a checkpoint and says how to resume."""
    import launch
    import rundir

    workers = check_parallel(jobs, backend)
    if seed is not None and seeds is not None:
        fail("--seed and --seeds exclude each other: --seeds 0-9 trains seeds 0 to 9, --seed 3 one seed")
    seed_list = parse_seed_list(seeds) if seeds is not None else None
    options = dict(task=task, seed=seed, **overrides)
    if resume and force:
        fail("--resume and --force exclude each other: --resume continues a run, --force overwrites it")
    if task is None and not resume:
        fail(f"name the TASK to train on: {', '.join(tasks.TASKS)}")
    try:
        if resume and out is not None:
            rundir.refuse_if_in_use(out)
        if resume and out is not None and (out / "group.json").exists():
            if seed_list is not None or group_size is not None:
                raise ValueError("--resume keeps the group's seeds and groups; drop --seeds and --group-size")
            plan, config = resumed_group(out, preset, options)
            run_dir = out
        elif resume:
            run_dir, config = resumed_config(out, preset, options)
        else:
            config = make_config(preset or "default", **options)
            check_budget(config)
            label = f"seed{config.seed}" if seed_list is None else f"seeds{launch.seeds_label(seed_list)}"
            run_dir = out if out is not None else default_run_dir(task, preset or "default", config.explore, label)
            rundir.prepare_run_dir(run_dir, force=force)
            if seed_list is not None:
                size = group_size or launch.default_group_size(len(seed_list), workers)
                if not isinstance(tasks.get_task(task), tasks.MazeTask):
                    size = 1  # MuJoCo simulators step from Python: a Sawyer group is one seed per process
                plan = {"seeds": seed_list, "groups": launch.plan_groups(seed_list, size),
                        "config": config.to_json()}
                rundir.write_json_atomic(run_dir / "group.json", plan)
    except (ValueError, FileExistsError, rundir.RunInUse) as error:
        fail(str(error))
    if resume:
        seed_dirs = [run_dir / f"seed{s}" for s in plan["seeds"]] if (run_dir / "group.json").exists() else [run_dir]
        if finished_already(seed_dirs, config):  # nothing rewritten: its summary and logs stay as they are
            console.print(f"{run_dir} has finished its budget of {config.env_steps:,} env steps: nothing to train "
                          "(give a larger --steps to go on)")
            raise typer.Exit(0)

    launch.single_threaded_xla()  # before JAX starts: the input is checked without it, so errors answer at once

    if seed_list is None and not (run_dir / "group.json").exists():
        summary = execute(config, run_dir, resume)
        summaries = [summary]
    else:
        summaries = execute_plan(plan, config, run_dir, workers, backend)
    if not all(s is not None and s["finished"] for s in summaries):
        console.print(f"stopped before the end of the budget; checkpoints are saved. Resume with:\n"
                      f"  sgcrl-mini train {config.task} --out {run_dir} --resume", soft_wrap=True)
        raise typer.Exit(130)


def resumed_group(out: Path, preset: Optional[str], options: dict):
    """The plan and shared config of the group in ``out``, with a new step budget if ``--steps`` was given."""
    import rundir

    if preset is not None:
        raise ValueError("--preset cannot be combined with --resume: the run keeps its saved config")
    plan = rundir.read_json(out / "group.json")
    saved = Config.from_json(plan["config"])
    config = kept_config(saved, {name: value for name, value in options.items() if name != "seed"})
    check_budget(config, max(steps_done(out / f"seed{seed}") for seed in plan["seeds"]), saved.env_steps)
    for seed in plan["seeds"]:  # refused before group.json takes a new budget (the trainer reads them in full)
        path = out / f"seed{seed}" / "checkpoint.npz"
        if path.exists() and rundir.checkpoint_meta(path) is None:
            raise ValueError(f"checkpoint {path} is damaged or not a checkpoint")
    if config != saved:
        rundir.write_json_atomic(out / "group.json", {**plan, "config": config.to_json()})
    return plan, config


def execute_plan(plan: dict, config, out: Path, workers: int, backend: str,
                 label: str = "") -> list[Optional[dict]]:
    """Train every group of ``plan`` (seeds of ``config``) under ``out/seedN``: in this process
    (:func:`in_this_process`), else on ``workers`` processes or Ray tasks. Returns the seeds' summaries (None for
    a seed that has none yet)."""
    import launch
    import rundir
    import training

    dir_of = lambda seed: (out / f"seed{seed}").resolve()  # noqa: E731
    config_of = lambda seed: dataclasses.replace(config, seed=seed).to_json()  # noqa: E731
    try:
        jobs = launch.jobs_for(plan["groups"], config_of, dir_of)
    except (ValueError, FileExistsError) as error:
        fail(str(error))
    done = len(plan["seeds"]) - sum(len(job.configs) for job in jobs)
    in_process = in_this_process(backend, workers, len(jobs))
    used = min(workers, len(jobs)) if backend == "local" else workers
    where = (f"{len(jobs)} group(s) of at most {max(map(len, plan['groups']))} seeds "
             + ("in this process" if in_process else f"on {used} {backend} worker(s)"))
    console.print(f"[bold]sgcrl-mini[/] {label}[cyan]{config.task}[/], seeds {launch.seeds_label(plan['seeds'])}: "
                  f"{where}" + (f", {done} finished already" if done else "") + f" -> {out}")
    display = Display(config.env_steps, plan["seeds"], tasks.get_task(config.task),
                      min(steps_done(dir_of(seed)) for seed in plan["seeds"]))
    stop = {"requested": False}
    try:
        with stop_on_ctrl_c(display, stop), display.live():
            if in_process:
                display.update([progress_of_dir(dir_of(seed), seed) for seed in plan["seeds"]])  # finished ones too
                for job in jobs:
                    if not stop["requested"]:
                        launch.run_job(job, on_progress=display.update, should_stop=lambda: stop["requested"])
            else:
                def watch():
                    display.update([progress_of_dir(dir_of(seed), seed) for seed in plan["seeds"]])

                launch.run_jobs(jobs, workers, backend, watch, stopping=lambda: stop["requested"])
    except (ValueError, rundir.RunInUse) as error:
        fail(str(error))
    except training.NonFiniteLoss as error:
        print(f"error: {error}", file=sys.stderr)
        raise typer.Exit(1)
    summaries = []
    for seed in plan["seeds"]:
        path = dir_of(seed) / "summary.json"
        summaries.append(rundir.read_json(path) if path.exists() else None)
    print_group_summary(summaries, out)
    return summaries


@contextmanager
def stop_on_ctrl_c(display: Display, stop: dict):
    """The first Ctrl-C asks training to stop at the end of its round (and checkpoint); a second one
    interrupts at once."""
    def request_stop(signum, frame) -> None:
        if stop["requested"]:
            raise KeyboardInterrupt
        stop["requested"] = True
        display.note = "stopping at the end of this round of episodes (Ctrl-C again to abort at once)"

    previous = signal.signal(signal.SIGINT, request_stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def execute(config, run_dir: Path, resume: bool) -> dict:
    """Run one training in this process under the live display, print its summary, and turn its failures into
    exit codes."""
    import rundir
    import training

    verb = "resuming" if resume else "training"
    console.print(f"[bold]sgcrl-mini[/] {verb} [cyan]{config.task}[/] (seed {config.seed}) -> {run_dir}")
    display = Display(config.env_steps, [config.seed], tasks.get_task(config.task),
                      steps_done(run_dir) if resume else 0)
    stop = {"requested": False}
    try:
        with stop_on_ctrl_c(display, stop), display.live():
            summary = training.train(config, run_dir, on_progress=display.update, resume=resume,
                                     should_stop=lambda: stop["requested"])
    except (ValueError, rundir.RunInUse) as error:  # a damaged or foreign checkpoint, found before any write
        fail(str(error))
    except training.NonFiniteLoss as error:
        print(f"error: {error}", file=sys.stderr)
        raise typer.Exit(1)
    print_summary(summary, run_dir)
    return summary


def resumed_config(out: Optional[Path], preset: Optional[str], options: dict):
    """The run directory ``out`` and its saved config, as :func:`kept_config` keeps it."""
    if out is None:
        raise ValueError("--resume needs --out DIR, the run directory to continue")
    if preset is not None:
        raise ValueError("--preset cannot be combined with --resume: the run keeps its saved config")
    if not (out / "config.json").exists() or not (out / "checkpoint.npz").exists():
        raise ValueError(f"no checkpoint to resume in {out} (expected config.json and checkpoint.npz)")
    try:
        saved = Config.from_json(json.loads((out / "config.json").read_text()))
    except (ValueError, TypeError) as error:
        raise ValueError(f"{out / 'config.json'} is damaged ({error})") from None
    config = kept_config(saved, options)
    check_budget(config, steps_done(out), saved.env_steps)
    return out, config


def kept_config(saved, options: dict):
    """The saved config of a run being resumed, with the new step budget of ``--steps`` if given. Any other
    option given on the command line must agree with the saved one."""
    differ = [f"{config_flag(name)} is {shown(getattr(saved, name))} there, not {shown(value)}"
              for name, value in options.items()
              if value is not None and name != "env_steps" and getattr(saved, name) != value]
    if differ:
        raise ValueError(f"--resume keeps the run's config: {'; '.join(differ)}")
    steps = options["env_steps"]
    return dataclasses.replace(saved, env_steps=steps) if steps else saved


def steps_done(run_dir: Path) -> int:
    """The env steps of a run directory's last checkpoint (0 without one)."""
    path = run_dir / "checkpoint.json"
    try:
        return int(json.loads(path.read_text())["counters"]["env_steps"]) if path.exists() else 0
    except (ValueError, KeyError, TypeError):
        raise ValueError(f"{path} is damaged") from None


SUMMARY_KEYS = ("task", "seed", "env_steps", "episodes", "updates", "wall_s", "first_success_episode",
                "final_eval_success", "best_eval_success", "cells_visited", "closest_goal_distance_cells")


def print_summary(summary: dict, run_dir: Path) -> None:
    table = Table(title=f"\nsummary ({run_dir / 'summary.json'})", show_header=False)
    for key in SUMMARY_KEYS:
        table.add_row(key, str(summary.get(key)))
    console.print(table)


def print_group_summary(summaries: list[Optional[dict]], out: Path) -> None:
    table = Table(title=f"\nsummaries ({out}/seedN/summary.json)")
    keys = SUMMARY_KEYS[1:]
    for key in keys:
        table.add_column(key.replace("_", " "), justify="right")
    for summary in summaries:
        if summary is not None:
            table.add_row(*(str(summary.get(key)) for key in keys))
    console.print(table)
    import analysis

    finished = [s for s in summaries if s is not None and s["finished"]]
    solved = sum(s["best_eval_success"] >= analysis.SOLVED for s in finished)
    console.print(f"solved (an evaluation with success >= {analysis.SOLVED}) in {solved} of {len(finished)} "
                  f"finished seeds" + (f", {len(summaries)} in all" if len(finished) < len(summaries) else ""))


@app.command()
@config_options(exclude=("task", "seed", "algo", "critic", "explore", "actor_goals", "entropy"))
def ablate(
    algo: Optional[str] = typer.Option(None, metavar="sac,sac-her",
                                       help="Compare SGCRL with these learners, comma-separated: the baselines of "
                                            "the paper's fig:baselines (SAC on the sparse reward, SAC + HER)."),
    critic: Optional[str] = typer.Option(None, metavar="monolithic",
                                         help="Compare the inner-product critic with this one; both run at batch "
                                              "32, as in the paper, the monolithic one without --repr-norm."),
    explore: Optional[str] = typer.Option(None, metavar="multi",
                                          help="Compare single-goal exploration with this one, whose actor "
                                               "learns the sampled goals it is commanded with (mixed goals)."),
    actor_goals: Optional[str] = typer.Option(None, metavar="|".join(CHOICES["actor_goals"]),
                                              help="Compare the preset's actor goals with these."),
    entropy: Optional[str] = typer.Option(None, metavar="|".join(ENTROPY_MODES),
                                          help="Compare the preset's entropy setting with this one."),
    grid: Optional[str] = typer.Option(None, help="Comma-separated axes to cross with all their values, e.g. "
                                                  "explore,actor-goals (the paper's 2x2 grid)."),
    task: str = typer.Option("spiral", help=f"Task: {', '.join(tasks.TASKS)}."),
    against: Optional[str] = typer.Option(None, metavar="TASK", help="Compare --task with this task under the "
                                          "same settings: --task impossible --against impossible-control is the "
                                          "impossible goal against a reachable one in the same place."),
    seeds: str = typer.Option("0-9", help="Seeds of every variant, e.g. 0-4 or 3,5,8; ten by default, "
                                               "as in RESULTS.md."),
    preset: str = typer.Option("default", metavar="|".join(PRESETS), help="Preset of every run; the settings "
                                                                          "below override it."),
    overrides: dict = None,
    group_size: Optional[int] = typer.Option(None, min=1, help="Seeds batched into one program. "
                                                               "[all on a GPU; on a CPU seeds/jobs, at most 5]"),
    jobs: Optional[int] = typer.Option(None, min=1, help="Worker processes for the groups. [number of cores]"),
    backend: str = typer.Option("local", metavar="local|ray",
                                help="Where groups run: 'local' processes or 'ray' tasks."),
    out: Optional[Path] = typer.Option(None, help="Ablation directory. [ablations/NAME]"),
    force: bool = typer.Option(False, "--force", help="Overwrite the ablation directory if it exists."),
    resume: bool = typer.Option(False, "--resume", help="Continue an ablation: finished runs are kept, "
                                                        "interrupted ones resumed, missing ones started."),
) -> None:
    """Train the SGCRL default and the named variant(s) on the same task, seeds and budget, then print a table
    (mean ± standard error over seeds) and write results.json and comparison.png."""
    import analysis
    import launch
    import rundir

    workers = check_parallel(jobs, backend)
    seed_list = parse_seed_list(seeds)
    varied = {axis: [value] for axis, value in (("critic", critic), ("explore", explore),
                                                 ("actor_goals", actor_goals), ("entropy", entropy)) if value}
    if algo:
        varied["algo"] = [value.strip() for value in algo.split(",")]
    if against:
        if against not in tasks.TASKS or against == task:
            fail(f"--against must name a task other than --task {task!r}; allowed: "
                 f"{', '.join(t for t in tasks.TASKS if t != task)}")
        varied["task"] = [against]
    for axis in (grid.split(",") if grid else []):
        axis = axis.strip().replace("-", "_")
        if axis not in analysis.GRID_AXES:
            fail(f"unknown --grid axis {axis!r}; allowed: "
                 f"{', '.join(a.replace('_', '-') for a in analysis.GRID_AXES)}")
        varied[axis] = list(analysis.AXES[axis])
    if not varied:
        fail("name at least one variant: --algo, --critic, --explore, --actor-goals, --entropy, --against or --grid")
    if resume and force:
        fail("--resume and --force exclude each other")
    try:
        base = make_config(preset, task=task, **overrides)
        check_budget(base)
        variants = analysis.ablation_variants(base, varied)
    except ValueError as error:
        fail(str(error))
    if len(variants) < 2:  # every variant named is the preset's own setting
        axis, values = next(iter(varied.items()))
        fail(f"{config_flag(axis)} {','.join(values)} is the {preset} preset's own setting: nothing to compare; "
             f"name another: {', '.join(v for v in analysis.AXES[axis] if v != getattr(base, axis))}")
    name = "-".join([axis for axis in varied if axis != "task"] + [task]) + (f"-against-{against}" if against else "")
    out = out if out is not None else Path("ablations") / name
    taken = out.exists() and any(out.iterdir())
    is_ablation = (out / "ablation.json").exists()
    if resume and not is_ablation:
        fail(f"--resume: no ablation to resume in {out} (no ablation.json); leave out --resume to start one, or "
             "correct --out")
    if taken and not is_ablation:
        fail(f"{out} holds files and no ablation (no ablation.json); --force overwrites only an ablation: choose "
             "another --out")
    if taken and not (force or resume):
        fail(f"ablation directory {out} already exists; pass --resume to continue it, --force to overwrite "
             "it, or --out to choose another")
    try:
        rundir.refuse_if_in_use(out)
    except rundir.RunInUse as error:
        fail(str(error))

    launch.single_threaded_xla()  # before JAX starts: the input is checked without it, so errors answer at once
    import training

    # Every worker busy: the variants' groups together fill the workers.
    size = group_size or launch.default_group_size(len(seed_list) * len(variants), workers)
    if not all(isinstance(tasks.get_task(config.task), tasks.MazeTask) for config in variants.values()):
        size = 1
    groups = launch.plan_groups(seed_list, size)
    plan = json.loads(json.dumps({"task": task, "preset": preset, "seeds": seed_list, "groups": groups,
                                  "varied": varied, "variants": {v: c.to_json() for v, c in variants.items()}}))
    if taken:
        saved = json.loads((out / "ablation.json").read_text())
        if resume:
            if {**saved, "groups": None} != {**plan, "groups": None}:
                fail(f"--resume: the ablation in {out} compared other variants, seeds or budgets")
            if group_size is not None and saved["groups"] != groups:
                fail(f"--resume: the ablation in {out} ran the groups {saved['groups']}; drop --group-size to "
                     "keep them")
            groups = plan["groups"] = saved["groups"]  # as train --resume keeps group.json's, whatever --jobs
        if force:  # the ablation's own files only: anything else in the directory stays
            import shutil

            for variant in saved["variants"]:
                shutil.rmtree(out / variant, ignore_errors=True)
            for file in ABLATION_FILES:
                (out / file).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    rundir.write_json_atomic(out / "ablation.json", plan)

    labelled = []  # (variant, job)
    for variant, config in variants.items():
        (out / variant).mkdir(exist_ok=True)
        labelled += [(variant, job) for job in launch.jobs_for(
            groups, lambda s, c=config: dataclasses.replace(c, seed=s).to_json(),
            lambda s, v=variant: (out / v / f"seed{s}").resolve())]
    jobs_ = [job for _, job in labelled]
    done = len(variants) * len(seed_list) - sum(len(job.configs) for job in jobs_)
    in_process = in_this_process(backend, workers, len(jobs_))
    where = "in this process" if in_process else f"on {min(workers, max(len(jobs_), 1))} {backend} worker(s)"
    console.print(f"[bold]sgcrl-mini ablate[/] {len(variants)} variants x {len(seed_list)} seeds: {len(jobs_)} "
                  f"group(s) to train {where}, {done} run(s) finished already -> {out}")
    base_values = base.to_json()
    for variant, config in variants.items():  # what a variant's learner made it leave at the paper's value
        others = {k: v for k, v in config.to_json().items() if k not in varied and v != base_values[k]}
        if others:
            console.print(f"{variant} also sets " + ", ".join(f"{k}={v}" for k, v in others.items()))
    display = Display(base.env_steps, [f"{v} {s}" for v in variants for s in seed_list])

    def watch():
        display.update([{**row, "seed": f"{v} {s}"} for v in variants for s in seed_list
                        if (row := progress_of_dir(out / v / f"seed{s}", s)) is not None])

    stop = {"requested": False}
    try:
        with stop_on_ctrl_c(display, stop), display.live():
            if in_process:
                for variant, job in labelled:
                    if not stop["requested"]:
                        launch.run_job(job, should_stop=lambda: stop["requested"], on_progress=lambda rows, v=variant:
                                       display.update([{**progress_of_loop(p), "seed": f"{v} {p.seed}"} for p in rows]))
            else:
                launch.run_jobs(jobs_, workers, backend, watch, stopping=lambda: stop["requested"])
    except training.NonFiniteLoss as error:
        print(f"error: {error}", file=sys.stderr)
        raise typer.Exit(1)
    unfinished = [f"{v}/seed{s}" for v in variants for s in seed_list
                  if launch.seed_status(out / v / f"seed{s}", variants[v].env_steps) != ("done",)]
    if unfinished:
        console.print(f"stopped with {len(unfinished)} run(s) unfinished; continue with: "
                      f"sgcrl-mini ablate ... --out {out} --resume", soft_wrap=True)
        raise typer.Exit(130)

    runs = {variant: [analysis.read_run(out / variant / f"seed{s}") for s in seed_list] for variant in variants}
    results = analysis.summarize(runs)
    rundir.write_json_atomic(out / "results.json", {"plan": plan, "results": results})
    analysis.plot_comparison(runs, out / "comparison.png", title=f"{task}: {name}")
    print_results(results, title=f"{task}, {len(seed_list)} seeds, {base.env_steps:,} env steps per run")
    console.print(f"wrote {out / 'results.json'} and {out / 'comparison.png'}", soft_wrap=True)


ABLATION_FILES = ("ablation.json", "results.json", "comparison.png", "plot.png")


def print_results(results: dict, title: str) -> None:
    import analysis

    table = Table(title=title, caption=f"p: each variant against {next(iter(results))}; Fisher's exact test on the "
                                       "seeds solved, a permutation test on the cells visited")
    # every cell whole, however narrow the terminal: a long name or interval folds onto more lines, never cut
    for column in ("variant", f"solved (eval ≥ {analysis.SOLVED}; 95 % interval)", "final eval success",
                   "first success episode", "never succeeded", "cells visited", "closest to s* (cells)",
                   "critic accuracy", "p (solved; cells)"):
        table.add_column(column, overflow="fold")
    for variant, r in results.items():
        low, high = r["solved_interval"]
        table.add_row(variant, f"{r['solved']}/{len(r['seeds'])} ({low:.2f}-{high:.2f})",
                      pm(r["final_eval_success"], r["final_eval_success_se"]),
                      pm(r["first_success_episode"], r["first_success_episode_se"], 0),
                      f"{r['never_succeeded']}/{len(r['seeds'])}", pm(r["cells_visited"], r["cells_visited_se"], 1),
                      pm(r["closest_goal_distance_cells"], r["closest_goal_distance_cells_se"], 1),
                      pm(r["critic_accuracy"], r["critic_accuracy_se"]),
                      f"{p_value(r['solved_p'])}; {p_value(r['cells_visited_p'])}" if "solved_p" in r else "-")
    console.print(table)


def p_value(p: float) -> str:
    return f"{p:.2f}" if p >= 0.01 else "< 0.01"


def pm(mean: Optional[float], se: Optional[float], digits: int = 2) -> str:
    """mean ± s.e.; one value has no standard error."""
    if mean is None:
        return "-"
    return f"{mean:.{digits}f} (one seed)" if se is None else f"{mean:.{digits}f} ± {se:.{digits}f}"


@app.command()
def plot(
    dirs: list[Path] = typer.Argument(..., metavar="DIR", help="Run directories or ablation directories.",
                                      show_default=False),
    out: Optional[Path] = typer.Option(None, help="PNG to write (one directory only). [DIR/plot.png, or "
                                                  "DIR/psi_norms.png with --psi-norms]"),
    psi_norms: bool = typer.Option(False, "--psi-norms", help="Instead, the paper's appendix figure (fig. repr) "
                                   "of a run's checkpoint: ‖ψ(g)‖² over goals (a maze's floor; a Sawyer task's "
                                   "top and side views, hand and object together), with its last evaluation "
                                   "paths. Needs an unnormalised ψ (--no-repr-norm or --preset paper)."),
) -> None:
    """Plot runs (learning curve, cells visited, trajectories on the maze over training) or ablations
    (mean ± standard error per variant)."""
    import analysis

    if out is not None and len(dirs) > 1:
        fail(f"--out takes one directory; without it each plot goes to DIR/{'psi_norms' if psi_norms else 'plot'}.png")
    if out is not None:
        check_output_file(out, "--out", ".png")
    kinds = [plot_kind(directory, psi_norms) for directory in dirs]  # every directory checked before any is drawn
    for directory, kind in zip(dirs, kinds):
        target = out if out is not None else directory / ("psi_norms.png" if psi_norms else "plot.png")
        try:
            if kind == "psi_norms":
                analysis.plot_psi_norms(directory, target)
            elif kind == "ablation":
                plan, runs = analysis.read_ablation(directory)
                analysis.plot_comparison(runs, target, title=f"{plan['task']}: {directory.resolve().name}")
            else:
                analysis.plot_run(directory, target)
        except ValueError as error:
            fail(f"{directory}: {error}")
        console.print(f"wrote {target}", soft_wrap=True)


def plot_kind(directory: Path, psi_norms: bool) -> str:
    """What ``plot`` draws for ``directory`` ('psi_norms', 'ablation' or 'run'), or a one-line refusal."""
    import analysis

    is_run = (directory / "metrics.jsonl").exists() and (directory / "config.json").exists()
    if (directory / "group.json").exists():
        fail(f"{directory} is a group of seeds (group.json): plot each seed's directory, {directory}/seedN")
    if psi_norms:
        if not (directory / "checkpoint.json").exists():
            fail(f"{directory} has no checkpoint to map ψ from (--psi-norms reads a run directory's checkpoint)")
        return "psi_norms"
    if (directory / "ablation.json").exists():
        if not analysis.read_ablation(directory)[1]:
            fail(f"{directory} holds no finished run yet")
        return "ablation"
    if is_run:
        if not (directory / "metrics.jsonl").read_text().strip():
            fail(f"{directory} has no evaluation yet to plot")
        return "run"
    fail(f"{directory} is neither a run directory (config.json, metrics.jsonl) nor an ablation directory "
         "(ablation.json)")


def check_output_file(path: Path, flag: str, suffix: str) -> None:
    """Refuse, before any work, an output file that could not be written: the wrong kind, or no such folder."""
    if path.suffix.lower() != suffix:
        fail(f"{flag} writes a {suffix[1:].upper()} file: give a name ending in {suffix}; got {str(path)!r}")
    if not path.parent.is_dir():
        fail(f"{flag} {str(path)!r}: the folder {str(path.parent)!r} does not exist")


@app.command("eval")
def evaluate(
    run: Path = typer.Argument(..., metavar="RUN", help="A run directory with a checkpoint.", show_default=False),
    episodes: int = typer.Option(20, min=1, help="Evaluation episodes."),
    seed: int = typer.Option(0, min=0, help="Seed of the evaluation episodes (and perturbations)."),
    perturb: Optional[str] = typer.Option(None, metavar="static|dynamic|all",
                                          help="Sawyer tasks: 'static' (object moved at the start), "
                                                     "'dynamic' (at t = 20 box, 50 peg and bin), or 'all': "
                                                     "unperturbed, static and dynamic on the same episodes, "
                                                     "each perturbed one with McNemar's exact p against "
                                                     "unperturbed."),
    video: Optional[Path] = typer.Option(None, help="Write the first episode as a GIF here."),
) -> None:
    """Run the saved deterministic policy on the single goal and report its success rate with a 95% interval."""
    import analysis

    if perturb is not None and perturb not in ("static", "dynamic", "all"):
        fail(f"--perturb must be one of static, dynamic, all; got {perturb!r}")
    if video is not None:
        check_output_file(video, "--video", ".gif")
    if not (run / "config.json").exists():
        fail(f"{run} is a group of seeds (group.json): evaluate each seed's directory, {run}/seedN"
             if (run / "group.json").exists() else f"{run} is not a run directory (no config.json)")
    kinds = [None, "static", "dynamic"] if perturb == "all" else [perturb]
    try:
        results = [analysis.evaluate_run(run, episodes, seed, kind, video if i == 0 else None)
                   for i, kind in enumerate(kinds)]
    except ValueError as error:
        fail(str(error))
    for kind, result in zip(kinds, results):
        low, high = result["ci95"]
        line = (f"{result['task']}: success {result['successes']}/{episodes} = {result['success_rate']:.2f} "
                f"(95% interval {low:.2f}-{high:.2f})" + (f", perturbation {kind}" if kind else ""))
        if perturb == "all" and kind:
            p = analysis.mcnemar_exact(result["episode_success"], results[0]["episode_success"])
            line += f", p = {p:.2g} against unperturbed (McNemar, paired episodes)"
        console.print(line, soft_wrap=True)  # one line per evaluation, whatever the width
    if video is not None:
        console.print(f"wrote {video}", soft_wrap=True)  # a path to copy: never broken over lines


if __name__ == "__main__":
    app()
