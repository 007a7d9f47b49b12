"""The live view of a run in the terminal: a bar of env steps, a row per seed, and for one seed on a maze the
maze itself with the cells visited and the last evaluation's path. Without a terminal, a plain line at most
every 10 seconds, when it changed. It reads what the loop reports (``training.Progress``) or what another
process writes (``metrics.jsonl``), and imports no JAX.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Optional

from rich.console import Console
from rich.table import Table

import tasks

console = Console()
if not console.is_terminal and "COLUMNS" not in os.environ:  # a pipe or a log file: whole tables, not 80 columns
    console = Console(width=160)


def fmt(value: Optional[float]) -> str:
    return "-" if value is None else f"{value:.3g}"


def progress_of_dir(run_dir: Path, seed: int) -> Optional[dict]:
    """What the display shows of a run that another process is writing: its newest metrics row."""
    import rundir

    row = rundir.last_row(run_dir)
    if row is None:
        return None
    return {"seed": seed, "env_steps": row["env_steps"], "episodes": row["episodes"],
            "eval_success": row.get("eval/success"), "cells_visited": row.get("train/cells_visited"),
            "closest": closest_to_goal(row.get("train/closest_goal_distance_cells"), row.get("eval/min_distance")),
            "first_success_episode": row.get("train/first_success_episode"),
            "accuracy": row.get("train/categorical_accuracy"), "wall_s": row.get("wall_s")}


def progress_of_loop(p) -> dict:
    return {"seed": p.seed, "env_steps": p.env_steps, "episodes": p.episodes, "eval_success": p.eval_success,
            "cells_visited": p.cells_visited,
            "closest": closest_to_goal(p.closest_goal_distance_cells, p.eval_min_distance),
            "first_success_episode": p.first_success_episode, "accuracy": p.metrics.get("categorical_accuracy"),
            "wall_s": p.wall_s, "visited": p.visited, "eval_path": p.eval_path}


def closest_to_goal(maze_cells, eval_distance):
    """The closest approach to s*: in maze cells (training's), or where there is no maze (a Sawyer task) the
    last evaluation's ‖s − s*‖."""
    return maze_cells if maze_cells is not None else eval_distance


def clock(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def maze_map(task, visited, path):
    """The maze drawn in the terminal, two characters a cell: walls grey, the cells training has visited
    shaded blue, the cells of the last evaluation's path marked in yellow, the start S and the goal s*."""
    import numpy as np
    from rich.text import Text

    walls = task.walls
    flat = lambda state: tuple(tasks.cell_of(np.asarray(state), walls.shape))  # noqa: E731
    on_path = {flat(state) for state in path} if path is not None else set()
    goal, start = flat(task.goal), flat(task.start)
    text = Text()
    for row in range(walls.shape[0]):
        for col in range(walls.shape[1]):
            cell = (row, col)
            shade = " on blue" if visited is not None and visited[row * walls.shape[1] + col] else ""
            if walls[cell]:
                text.append("  ", style="on grey35")
            elif cell == goal:
                text.append("s*", style="bold red" + shade)
            elif cell == start:
                text.append("S ", style="bold green" + shade)
            elif cell in on_path:
                text.append("::", style="bold yellow" + shade)
            else:
                text.append("  ", style=shade.strip())
        text.append("\n")
    text.append("blue: visited in training   ", style="dim")
    text.append("::", style="bold yellow")
    text.append(": last evaluation   S: start   s*: the single goal", style="dim")
    return text


class Display:
    """The live view of one or many seeds: a bar of env steps with the run's elapsed time (across resumes) and
    the time remaining, a row per seed with the evaluation success on s*, cells visited (object cells for a
    Sawyer task), the closest approach to s* (maze cells; on a Sawyer task the last evaluation's ‖s − s*‖) and
    the first successful episode, and for one seed
    on a maze a map of the cells visited and the last evaluation's path. Without a terminal (a pipe, nohup, a
    cluster job), a plain line at most every 10 seconds, when it changed."""

    plain_every_s = 10.0
    speed_window_s = 600.0  # the pace behind "remaining": a long run reports a row only every minute or so

    def __init__(self, env_steps: int, seeds: list, task=None, done: int = 0):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.seeds, self.rows, self.note, self.task = seeds, {}, "", task
        self.bar = Progress(TextColumn("env steps per seed"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("elapsed {task.fields[elapsed]}  remaining"), TimeRemainingColumn(),
                            console=console, speed_estimate_period=self.speed_window_s)
        self.bar_task = self.bar.add_task("train", total=env_steps, completed=done, elapsed=clock(0))
        self.last_plain, self.last_line = 0.0, None

    def live(self):
        import contextlib

        from rich.live import Live

        if not console.is_terminal:
            return contextlib.nullcontext()
        return Live(self, console=console, refresh_per_second=4)

    def update(self, rows: list) -> None:
        for row in rows:
            if row is not None:
                row = row if isinstance(row, dict) else progress_of_loop(row)
                self.rows[row["seed"]] = row
        if self.rows:
            wall_s = max(r.get("wall_s") or 0.0 for r in self.rows.values())
            self.bar.update(self.bar_task, completed=min(r["env_steps"] for r in self.rows.values()),
                            elapsed=clock(wall_s))
        if not console.is_terminal and time.monotonic() - self.last_plain >= self.plain_every_s:
            self.last_plain, line = time.monotonic(), self.plain_line()
            if line != self.last_line:  # another process's logs change only at its evaluations
                self.last_line = line
                print(line, flush=True)

    def plain_line(self) -> str:
        parts = [f"seed {r['seed']}: {r['env_steps']:,} env steps, eval {fmt(r['eval_success'])}, "
                 f"{r['cells_visited']} cells, closest {fmt(r['closest'])}" for r in self.rows.values()]
        if not parts:
            return "starting"
        remaining = self.bar.tasks[0].time_remaining
        when = f"elapsed {self.bar.tasks[0].fields['elapsed']}, remaining " + (
            clock(remaining) if remaining is not None else "-")
        return when + " | " + " | ".join(parts)

    def __rich__(self):
        from rich.console import Group
        from rich.text import Text

        sawyer = self.task is not None and not isinstance(self.task, tasks.MazeTask)
        table = Table(box=None, pad_edge=False)
        for column in ("seed", "env steps", "eval success", "object cells" if sawyer else "cells visited",
                       "eval's closest ‖s − s*‖" if sawyer else "closest to s*", "first success", "critic accuracy"):
            table.add_column(column, justify="right")
        for seed in self.seeds:
            r = self.rows.get(seed)
            if r is None:
                table.add_row(str(seed), "warm-up" if len(self.seeds) == 1 else "waiting", "-", "-", "-", "-", "-")
                continue
            first = r["first_success_episode"]
            table.add_row(str(seed), f"{r['env_steps']:,}", fmt(r["eval_success"]), str(r["cells_visited"]),
                          fmt(r["closest"]), f"{first:,}" if first is not None else "-", fmt(r["accuracy"]))
        parts = [self.bar, table]
        if isinstance(self.task, tasks.MazeTask) and len(self.seeds) == 1 and self.rows:
            row = next(iter(self.rows.values()))
            parts.append(maze_map(self.task, row.get("visited"), row.get("eval_path")))
        return Group(*parts, Text(self.note)) if self.note else Group(*parts)
