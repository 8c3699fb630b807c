"""The harness's settings as data: one registry of named presets, as ``sb3_rmbil.presets`` is for RMBIL.

A :class:`HarnessPreset` holds everything a run needs besides its cells: the RMBIL configuration of ``rmbil``,
``mbil`` and the dynamics experiment (a preset of ``sb3_rmbil.presets.PRESETS`` plus overrides of
``RMBILConfig``), the gains RMBIL is evaluated at, the overrides of every other learner's defaults
(``Learner.defaults``), and the :class:`~benchmarks.harness.config.HarnessConfig` fields. The CLI only chooses a
preset (``--quick``) and overrides single fields with its flags. Changing a preset changes the settings of the runs
made with it: a resumed run refuses other settings (pass a new ``--name``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

from sb3_rmbil.registry import Registry


@dataclass(frozen=True)
class HarnessPreset:
    """One named set of harness settings.

    Attributes:
        rmbil_preset: Preset of ``sb3_rmbil.presets.PRESETS`` for ``rmbil`` and ``mbil``.
        rmbil_overrides: Overrides of ``RMBILConfig`` fields for both (the harness passes the env's spaces and
            ``sample_period=env.unwrapped.dt`` itself).
        eval_gains: ``K_n`` values RMBIL is evaluated at (paper Fig. 4: 0.1, 1 and 10).
        rmbil_members: Fits per ``rmbil`` and ``mbil`` cell (an ``RMBILEnsemble`` when > 1), as the harness BC is an
            ensemble of 5 policies.
        methods: Per method, overrides of its learner's defaults.
        harness: Overrides of :class:`~benchmarks.harness.config.HarnessConfig` fields.
        demos: Numbers of demonstrations of the demos sweep.
        seeds: Training seeds ``0..seeds-1``.
        dyn_demos: Training demonstrations of the dynamics experiment.
        experiments: What a run does when ``--experiment`` is not given.
    """

    rmbil_preset: str = "default"
    rmbil_overrides: dict[str, Any] = field(default_factory=dict)
    eval_gains: tuple[float, ...] = (0.1, 1.0, 10.0)
    rmbil_members: int = 1
    methods: dict[str, dict[str, Any]] = field(default_factory=dict)
    harness: dict[str, Any] = field(default_factory=dict)
    demos: tuple[int, ...] = (1, 5, 10, 25, 50)
    seeds: int = 3
    dyn_demos: tuple[int, ...] = (40,)
    experiments: str = "demos"

    def method_settings(
        self,
        gail_steps: int | None = None,
        gail_every: int | None = None,
        gail_robust_budgets: list[int] | None = None,
    ) -> dict[str, dict[str, Any]]:
        """Per-method settings of a run with this preset.

        Args:
            gail_steps: GAIL's training budget in env steps (overrides ``total_timesteps``).
            gail_every: Steps between GAIL checkpoints (overrides ``checkpoint_every``).
            gail_robust_budgets: GAIL checkpoints evaluated as ``gail[<budget>]`` in the robustness experiment
                (overrides ``robust_budgets``; None: every checkpoint).
        """
        rmbil = dict(preset=self.rmbil_preset, overrides=copy.deepcopy(self.rmbil_overrides), n_members=self.rmbil_members)
        out: dict[str, dict[str, Any]] = {name: {} for name in ("bc", "dart", "gail", "mbil")}
        for name, settings in self.methods.items():
            out[name] = copy.deepcopy(settings)
        out["rmbil"] = dict(rmbil, eval_gains=list(self.eval_gains))
        out["mbil"] = {**copy.deepcopy(rmbil), **out["mbil"]}
        if gail_steps is not None:
            out["gail"]["total_timesteps"] = int(gail_steps)
        if gail_every is not None:
            out["gail"]["checkpoint_every"] = int(gail_every)
        if gail_robust_budgets is not None:
            out["gail"]["robust_budgets"] = [int(b) for b in gail_robust_budgets]
        return out


#: The harness presets by name.
HARNESS_PRESETS: Registry[HarnessPreset] = Registry(
    "harness preset",
    {
        # The runs of benchmarks/results: every learner at its documented defaults, 50 evaluation episodes; RMBIL and
        # MBIL as ensembles of 3 fits, which cost about what the 5-policy BC does (benchmarks/results/speed). One of 8
        # single Hopper fits rated alone fell to 0.74 (benchmarks/results/hopper_fast_noval).
        "default": HarnessPreset(rmbil_members=3),
        # The quick tier (CI): every method and experiment in a few minutes on 2 cores. Nothing here is meant to learn.
        "quick": HarnessPreset(
            rmbil_overrides=dict(
                dynamics_epochs=1, controller_epochs=1, robust_epochs=1, generator_epochs=1, generator_closed_loop_epochs=1
            ),
            methods={
                "bc": dict(n_batches=20, log_interval=10, n_members=2),
                "dart": dict(n_batches=20, log_interval=10, n_members=2, rounds=1, max_episode_steps=100),
                "gail": dict(
                    total_timesteps=128,
                    checkpoint_every=64,
                    checkpoint_eval_episodes=1,
                    n_envs=1,
                    ppo=dict(rollout_steps=64, batch_size=32, n_epochs=1),
                    disc=dict(demo_batch_size=32, gen_replay_buffer_capacity=64, n_disc_updates_per_round=1),
                ),
            },
            harness=dict(
                eval_episodes=2,
                robust_episodes=2,
                robust_steps=100,
                robust_demos=1,
                max_demo_steps=200,
                dyn_heldout=1,
                dyn_steps=20,
                eval_envs=2,
            ),
            demos=(1,),
            seeds=1,
            dyn_demos=(1,),
            experiments="all",
        ),
    },
)
