"""The configuration of a run: the hyperparameters of ``tab:hyperparameters`` and the presets.

``Config`` is the one source of truth for every setting: its fields' defaults are the paper's, their help
strings are what ``sgcrl-mini train --help`` prints, and ``PRESETS`` holds the values a preset changes. This
module needs no JAX, so the command line can document itself at once.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from dataclasses import dataclass, field
from typing import Any

import tasks


def _param(default: Any, help: str) -> Any:
    return field(default=default, metadata={"help": help})


CRITICS = ("inner", "monolithic")
EXPLORE_MODES = ("single", "multi")
ACTOR_GOALS = ("mixed", "single")
ENTROPY_MODES = ("off", "adaptive", "fixed")
BATCH_MODES = ("iid", "episodes")
ALGOS = ("sgcrl", "sac", "sac-her")
LAYER_NORM_PARTS = ("none", "critic", "actor", "both")
ENERGIES = ("dot", "neg-l2")
INFONCE_DIRECTIONS = ("forward", "backward", "symmetric")
# The fields that take one of a few values, and those values.
CHOICES = {"algo": ALGOS, "explore": EXPLORE_MODES, "actor_goals": ACTOR_GOALS, "critic": CRITICS,
           "entropy": ENTROPY_MODES, "batches": BATCH_MODES, "layer_norm": LAYER_NORM_PARTS, "energy": ENERGIES,
           "infonce": INFONCE_DIRECTIONS}
# The options of SGCRL's critic and networks that are not the paper's, each with the value that leaves it off.
SGCRL_OPTIONS_OFF = {"repr_norm": False, "layer_norm": "none", "energy": "dot", "infonce": "forward", "blocks": 0}


@dataclass(frozen=True)
class Config:
    """Everything that defines a run. The defaults are the paper's (``tab:hyperparameters``; the release's where
    the table is silent)."""

    task: str = _param("spiral", "Task name (see `sgcrl-mini tasks`).")
    seed: int = _param(0, "Seed of everything: network init, sampling, environment noise.")
    algo: str = _param("sgcrl", "Learner: 'sgcrl' = the contrastive critic, no reward; 'sac' = SAC on the sparse "
                                "success reward; 'sac-her' = the same with HER's future relabelling (fig:baselines).")
    env_steps: int = _param(2_000_000, "Environment steps to train for, all parallel envs together (2M is ours: "
                                       "the paper states no budget, the release's default is 8M).")
    num_envs: int = _param(4, "Parallel environments collecting in lockstep (the release runs 4 actors).")
    actor_lag: int = _param(0, "Emulate asynchronous actors: env i collects with the policy of i mod "
                               "(actor_lag + 1) rounds (with --refresh-every, refreshes) ago.")
    explore: str = _param("single", "Goal of each exploration episode: 'single' = s* (SGCRL), 'multi' = sampled.")
    actor_goals: str = _param("mixed", "Actor-loss goals: 'mixed' = half future, half rolled; 'single' = s*.")
    critic: str = _param("inner", "Critic: 'inner' = φ(s,a)·ψ(g); 'monolithic' = one MLP Q(s,a,g).")
    entropy: str = _param("off", "Entropy coefficient α: 'off' = 0 as released; 'adaptive' = trained toward "
                                 "--target-entropy (the paper's text: adaptive, target 0); 'fixed' = 1 (log "
                                 "α = 0, as the release's comment reads). SAC always adapts α toward entropy "
                                 "-dim(A).")
    target_entropy: float = _param(0.0, "Entropy that '--entropy adaptive' steers the policy to: 0 as the paper's "
                                        "text says; -2 (= -dim(A) on the maze, SAC's usual target) lets its std "
                                        "shrink once the noise has found s*: with --repr-norm --actor-goals single "
                                        "(the default preset's) and 64-64 networks -2 solved 16 of 20 spiral seeds "
                                        "by 4M env steps, -1 13, 0 5; with the paper's critic fewer seeds explore "
                                        "(BENCHMARKS.md).")
    batch_size: int = _param(256, "Minibatch size B: rows of the B×B logits matrix.")
    batches: str = _param("iid", "Rows of a batch: 'iid' = each its own episode and time; 'episodes' = each "
                                 "fused call walks B episodes through consecutive times, as the release does.")
    learning_rate: float = _param(3e-4, "Adam learning rate (critic, actor and α).")
    adam_eps: float = _param(1e-7, "Adam epsilon (the release's 1e-7, not optax's 1e-8).")
    gamma: float = _param(0.99, "Discount γ: future goals are s_{t+Δ} with Δ ~ Geom(1-γ), truncated.")
    hidden: tuple[int, ...] = _param((256, 256), "Hidden layer sizes of φ, ψ and the policy.")
    repr_dim: int = _param(64, "Dimension of the representations φ(s,a) and ψ(g).")
    logsumexp_coef: float = _param(0.01, "Weight of the logsumexp² regulariser in the critic loss.")
    repr_norm: bool = _param(False, "Bound the critic as the release's repr_norm + repr_norm_temp switches do: "
                                    "φ(s,a) and ψ(g) each divided by its l2 norm, then φ by exp(s), s one learned "
                                    "log-temperature starting at 0, so that the logits start in [-1, 1]. Inner "
                                    "critic only.")
    layer_norm: str = _param("none", "LayerNorm without learned gain or bias between each hidden Dense layer and "
                                     "its ReLU (Dense, LayerNorm, activation, as JaxGCRL's use_ln), in the "
                                     "'critic' (φ and ψ, or the monolithic Q), the 'actor', 'both' or 'none'.")
    energy: str = _param("dot", "Critic logits f(s,a,g): 'dot' = φ(s,a)·ψ(g) (the release's); 'neg-l2' = "
                                "-‖φ(s,a) - ψ(g)‖₂ (JaxGCRL's 'norm' energy, the choice of Wang et al. 2025). "
                                "Inner critic only.")
    infonce: str = _param("forward", "Direction of the InfoNCE softmax over the B×B logits, and of the "
                                     "logsumexp² regulariser: 'forward' = over the goals of each (s,a) row (the "
                                     "release's); 'backward' = over the (s,a) rows of each goal (Bastankhah et al. "
                                     "2026); 'symmetric' = the mean of the two losses (as JaxGCRL's sym_infonce, "
                                     "which sums them).")
    blocks: int = _param(0, "Residual depth of Wang et al. 2025 ('1000 Layer Networks'): N > 0 makes φ, ψ (or the "
                            "monolithic Q) and the policy torso Dense(width), LayerNorm, Swish, then N blocks of "
                            "4 × (Dense, LayerNorm, Swish) with a skip around each (then the output layer), with "
                            "width = the first --hidden size; 0 = the ReLU MLP of --hidden.")
    tau: float = _param(0.005, "SAC: the target networks' EMA term (tab:hyperparameters).")
    her_ratio: float = _param(0.8, "sac-her: fraction of rows whose goal is relabelled to a later state of their "
                                   "episode (HER's 'future' strategy with k = 4 goals per transition: 4/5).")
    warmup_steps: int = _param(10_000, "Uniform-random transitions collected before the first update (the "
                                       "paper's 10k; the default preset's 14k is what the release's actors "
                                       "ran on the spiral, by its published logs).")
    buffer_steps: int = _param(1_000_000, "Replay capacity in transitions (whole episodes, FIFO).")
    updates_per_env_step: float = _param(1.0, "Gradient updates per environment step (the replay ratio).")
    updates_per_call: int = _param(50, "Updates fused into one jitted call with lax.scan (speed only).")
    refresh_every: int = _param(0, "Env steps of an episode between the learner's updates, so that successive "
                                   "policies drive one episode (the release's actors refresh every step); "
                                   "0 = collect whole episodes, then update.")
    eval_every: int = _param(10_000, "Evaluate the deterministic policy on s* every this many env steps.")
    eval_episodes: int = _param(10, "Episodes per evaluation.")
    checkpoint_every: int = _param(100_000, "Write a checkpoint every this many env steps (and at the end).")
    tensorboard: bool = _param(False, "Also write metrics.jsonl's rows as TensorBoard event files in "
                                      "RUN_DIR/tensorboard (the tensorboard extra).")

    def __post_init__(self):
        for name, allowed in CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}; got {getattr(self, name)!r}")
        task = tasks.get_task(self.task)
        positive = ["env_steps", "num_envs", "batch_size", "repr_dim", "updates_per_call", "eval_every",
                    "eval_episodes", "checkpoint_every", "buffer_steps"]
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive integer; got {value!r}")
        if self.tensorboard and importlib.util.find_spec("tensorboard") is None:
            raise ValueError("tensorboard needs TensorBoard: pip install -e '.[tensorboard]'")
        if self.batch_size < 2:
            raise ValueError(f"batch_size must be >= 2 (the B×B logits need negatives); got {self.batch_size!r}")
        if not self.hidden or any(not isinstance(h, int) or h <= 0 for h in self.hidden):
            raise ValueError(f"hidden must be positive integers; got {self.hidden!r}")
        if isinstance(self.refresh_every, bool) or not isinstance(self.refresh_every, int) or \
                not 0 <= self.refresh_every <= task.episode_length:
            raise ValueError(f"refresh_every must be an integer in [0, {task.episode_length}] (the episode length); "
                             f"got {self.refresh_every!r}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0; got {self.warmup_steps!r}")
        if not isinstance(self.actor_lag, int) or not 0 <= self.actor_lag < self.num_envs:
            raise ValueError(f"actor_lag must be an integer in [0, num_envs); got {self.actor_lag!r}")
        if not isinstance(self.repr_norm, bool):  # a ValueError as every config error, which the CLI reports
            raise ValueError(f"repr_norm must be true or false; got {self.repr_norm!r}")  # noqa: TRY004
        if isinstance(self.blocks, bool) or not isinstance(self.blocks, int) or self.blocks < 0:
            raise ValueError(f"blocks must be a non-negative integer; got {self.blocks!r}")
        if self.blocks > 0 and self.layer_norm != "none":
            raise ValueError("layer_norm must be none when blocks > 0: the residual networks normalise every layer")
        if self.critic == "monolithic" and self.repr_norm:
            raise ValueError("repr_norm must be false with the monolithic critic: it normalises the representations "
                             "φ(s,a) and ψ(g) of the inner critic")
        if self.critic == "monolithic" and self.energy != "dot":
            raise ValueError("energy must be dot with the monolithic critic, whose logit is its output Q(s,a,g): "
                             "neg-l2 compares the representations φ(s,a) and ψ(g) of the inner critic")
        if self.algo != "sgcrl":
            for name, off in SGCRL_OPTIONS_OFF.items():
                if getattr(self, name) != off:
                    raise ValueError(f"{name} must be {str(off).lower()} with algo {self.algo}: it shapes SGCRL's "
                                     "contrastive critic and networks")
        if self.algo != "sgcrl" and (self.critic, self.actor_goals) != ("inner", "mixed"):
            raise ValueError(f"critic and actor_goals choose SGCRL's critic and actor goals; algo {self.algo} "
                             "learns twin Q functions on its own goals")
        if not 0 < self.tau <= 1 or not 0 <= self.her_ratio <= 1:
            raise ValueError(f"tau must be in (0, 1] and her_ratio in [0, 1]; got {self.tau!r}, {self.her_ratio!r}")
        if not 0 < self.gamma < 1:
            raise ValueError(f"gamma must be in (0, 1); got {self.gamma!r}")
        if not self.learning_rate > 0 or not self.adam_eps > 0:
            raise ValueError("learning_rate and adam_eps must be > 0")
        if not math.isfinite(self.target_entropy):
            raise ValueError(f"target_entropy must be a finite number; got {self.target_entropy!r}")
        if not self.updates_per_env_step > 0:
            raise ValueError(f"updates_per_env_step must be > 0; got {self.updates_per_env_step!r}")
        if self.buffer_steps < self.warmup_steps:
            raise ValueError(f"buffer_steps ({self.buffer_steps}) must be >= warmup_steps ({self.warmup_steps})")
        round_steps = self.num_envs * task.episode_length
        first_update = max(math.ceil(self.warmup_steps / round_steps), 1) * round_steps
        if self.batch_size > min(first_update, self.buffer_steps):
            raise ValueError(f"batch_size ({self.batch_size}) is larger than the {first_update} transitions the "
                             "buffer holds at the first update; lower batch_size or raise warmup_steps")

    @classmethod
    def help(cls, name: str) -> str:
        return next(f.metadata["help"] for f in dataclasses.fields(cls) if f.name == name)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> Config:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown config fields: {', '.join(sorted(unknown))}")
        data = dict(data)
        if "hidden" in data:
            data["hidden"] = tuple(data["hidden"])
        return cls(**data)


# `paper` is tab:hyperparameters exactly: one update of batch 256 per environment step. `default` is a
# miniature of it for a CPU, and BENCHMARKS.md records the measurements behind each value. Its engineering knobs
# (16 envs, 0.25 updates per env step, batch 32: 32x fewer sampled transitions per env step) make the same
# algorithm 20-35x cheaper per env step (section 1's ≈ 7-10 ms of one core
# against ≈ 300 µs, section 9). At that scale, with 64-64 networks, the paper's critic and actor
# parked most seeds (3 of seeds 0-9 solved by 8M env steps); three options that published work backs then met
# the rule fixed for a new default (>= 8 of seeds 0-9 and >= 7 of seeds 100-109 solved at its budget), 8 and 8
# by 4M env steps (section 9): the release's bounded critic (its repr_norm and repr_norm_temp switches), the
# actor trained on s* alone (the analysis of Bastankhah et al. 2026) and SAC's entropy target -dim(A) = -2
# (Haarnoja et al. 2018) for the adaptive α. With those, the paper's 256-256 networks met the same rule by 2M
# env steps (8 of seeds 0-9 by 0.61M, 7 of 100-109 by 0.79M; section 9, the ladder), four to six times sooner.
# The release's actors stayed random for 13.8k transitions on the spiral (by its published logs), not the
# table's 10k: a 14k warm-up met the same rule again, 9 and 9 by 0.61M (section 9, "The release's warm-up").
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "default": {"num_envs": 16, "updates_per_env_step": 0.25, "batch_size": 32,
                "entropy": "adaptive", "target_entropy": -2.0, "repr_norm": True, "actor_goals": "single",
                "warmup_steps": 14_000, "env_steps": 2_000_000},
}


def not_applicable(algo: str = "sgcrl", critic: str = "inner", explore: str = "single") -> set[str]:
    """The fields whose preset value a run with this learner, critic and exploration leaves at the paper's: a
    baseline has none of SGCRL's critic options, the monolithic critic no φ and ψ to normalise or compare, and
    an actor commanded with sampled goals must learn them (actor goals 'mixed'). ``applicable`` applies it."""
    if algo != "sgcrl":
        return {*SGCRL_OPTIONS_OFF, "critic", "actor_goals"}
    return ({"repr_norm", "energy"} if critic == "monolithic" else set()) | \
        ({"actor_goals"} if explore == "multi" else set())


def applicable(values: dict[str, Any], named) -> dict[str, Any]:
    """``values`` with each field the run's learner cannot use (``not_applicable``) back at the paper's value
    (``Config``'s default), unless it is in ``named``: what was asked for is kept, and ``Config`` checks it."""
    learner = {k: values[k] for k in ("algo", "critic", "explore") if k in values}
    return {**values, **{name: Config.__dataclass_fields__[name].default
                         for name in not_applicable(**learner) - set(named)}}


def make_config(preset: str = "default", **overrides: Any) -> Config:
    """The preset's config with ``overrides`` applied (``None`` values are ignored)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; allowed: {', '.join(PRESETS)}")
    given = {k: v for k, v in overrides.items() if v is not None}
    return Config(**applicable({**PRESETS[preset], **given}, named=given))
