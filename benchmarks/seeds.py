"""BENCHMARKS.md, "Many seeds at once": wall time, throughput and peak memory of groups of seeds.

    python benchmarks/seeds.py --sizes 1,2,5,10,20 --steps 1000000 [--critic monolithic] [--jobs 2]

Each size G runs ``sgcrl-mini train spiral --seeds 0-(G-1)`` (the default preset, its default grouping over
``--jobs`` worker processes) back to back, with nothing else running. Throughput is seeds x env steps per wall
second; its ratio to G = 1 is what batching and the second core buy. Peak memory is each worker process's
(``summary.json["peak_rss_mb"]``), summed over the groups and divided by G.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).parents[1]


def run(size: int, steps: int, extra: list[str]) -> dict:
    out = Path(tempfile.mkdtemp()) / "group"
    command = [sys.executable, "-m", "cli", "train", "spiral", "--seeds", f"0-{size - 1}", "--steps", str(steps),
               "--out", str(out), *extra]
    start = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True, cwd=ROOT,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    wall = time.perf_counter() - start
    if result.returncode != 0:
        raise SystemExit(result.stderr)
    plan = json.loads((out / "group.json").read_text())
    summaries = {seed: json.loads((out / f"seed{seed}" / "summary.json").read_text()) for seed in plan["seeds"]}
    group_peaks = [max(summaries[s]["peak_rss_mb"] for s in group) for group in plan["groups"]]
    fractions = [summaries[group[0]]["time_fractions"] for group in plan["groups"]]
    shutil.rmtree(out.parent)
    return {"seeds": size, "groups": plan["groups"], "wall_s": round(wall, 1),
            "seed_env_steps_per_s": round(size * steps / wall),
            "peak_rss_mb_per_seed": round(sum(group_peaks) / size, 1),
            "peak_rss_mb_per_process": max(group_peaks),
            "collect_plus_evaluate": round(max(f["collect"] + f["evaluate"] for f in fractions), 3)}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", default="1,2,5,10,20")
    parser.add_argument("--steps", type=int, default=8_000_000)
    parser.add_argument("--critic", default="inner")
    parser.add_argument("--jobs", type=int, default=None)
    args = parser.parse_args()
    extra = ["--critic", args.critic] + (["--batch-size", "32"] if args.critic == "monolithic" else [])
    extra += ["--jobs", str(args.jobs)] if args.jobs else []
    rows = []
    for size in map(int, args.sizes.split(",")):
        rows.append(run(size, args.steps, extra))
        rows[-1]["throughput_ratio_to_one_seed"] = round(rows[-1]["seed_env_steps_per_s"]
                                                         / rows[0]["seed_env_steps_per_s"], 2)
        print(json.dumps(rows[-1]), flush=True)


if __name__ == "__main__":
    main()
