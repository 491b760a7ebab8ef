"""``sdqn-rollout``: watch a policy drive one job; writes a GIF (and an MP4), a PNG frame (Hydra app).

The same overrides as every other app. ``policy=planner`` needs no run directory (``planner=
shortest_path|pibt|token_passing``); ``policy=ann|student|snn`` reads the trained ANN
(``source_checkpoint``: ``policy_best.pt`` when present, else ``policy.pt``) / ``student.pt`` /
``snn.json`` from ``source=<run dir>``, whose ``config.json`` is the base of the
configuration as for ``sdqn-eval`` (:func:`~sdqn_torchrl.config.compose_run_config`).
``rollout.safety_filter`` (default: as ``sdqn-eval``, on for the student and the SNN) and
``eval.safety_fallback=stay|best_safe`` choose the action check.

Examples::

    sdqn-rollout                                                # shortest-path planner, 1 AGV
    sdqn-rollout policy=planner planner=pibt env.num_agvs=8 rollout.steps=600
    sdqn-rollout source=outputs/quickstart/<run> policy=snn
    sdqn-rollout source=<run> policy=ann env.num_agvs=4 \\
        rollout.safety_filter=true eval.safety_fallback=best_safe rollout.out=my/rollout
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
from omegaconf import DictConfig

from sdqn_torchrl.apps._hydra import CONFIG_PATH, output_dir, user_errors

POLICIES = ("planner", "ann", "student", "snn")


def build_policy(cfg: DictConfig, layout):
    """``(policy module, title, safety filter on)`` for ``cfg.policy``."""
    from sdqn_torchrl.modules import make_planner

    name = cfg.policy
    if name not in POLICIES:
        raise ValueError(f"policy must be one of {list(POLICIES)} for sdqn-rollout, got {name!r}")
    safety = cfg.rollout.safety_filter
    if name == "planner":
        import inspect

        from sdqn_torchrl.modules.planners import PLANNERS, planner_class

        if cfg.planner not in PLANNERS:
            raise ValueError(f"planner must be one of {sorted(PLANNERS)}, got {cfg.planner!r}")
        accepted = inspect.signature(planner_class(cfg.planner)).parameters
        kwargs = {k: v for k, v in (("seed", cfg.seed), ("device", cfg.device)) if k in accepted}
        policy = make_planner(cfg.planner, layout, **kwargs)
        safety = bool(cfg.eval.safety_filter) if safety is None else bool(safety)
        return policy, f"planner: {cfg.planner}", safety

    from sdqn_torchrl.pipeline import load_snn
    from sdqn_torchrl.snn import to_spiking_policy
    from sdqn_torchrl.training.dqn import make_qvalue_actor
    from sdqn_torchrl.training.policy_files import load_qnet, trained_ann_path

    if not cfg.source:
        raise ValueError(
            f"policy={name} needs source=<run directory> (written by sdqn-train or sdqn-pipeline); "
            "policy=planner needs none"
        )
    run_dir = Path(cfg.source).resolve()
    if not run_dir.is_dir():
        raise ValueError(f"source={cfg.source!r} is not a directory")
    # ann / snn: the trained ANN of source_checkpoint (default: the validation-selected one)
    file = "student.pt" if name == "student" else trained_ann_path(cfg, run_dir).name
    net = load_qnet(cfg, run_dir / file)
    grid = tuple(getattr(net, "grid_shape", layout.shape))
    if grid != tuple(layout.shape):
        raise ValueError(
            f"the network in {run_dir / file} was built for a {grid[0]}x{grid[1]} grid, the "
            f"layout {cfg.env.layout!r} is {layout.shape[0]}x{layout.shape[1]}: use a layout of "
            "its size (any fleet size works: env.num_agvs=<n>)"
        )
    actor = make_qvalue_actor(net, cfg.env.num_actions)
    default_safety = bool(cfg.eval.safety_filter) if name == "ann" else True
    safety = default_safety if safety is None else bool(safety)
    if name == "snn":
        snn = load_snn(cfg, run_dir)
        actor = to_spiking_policy(actor, snn=snn)
        return actor, f"SNN (T={snn.timesteps})", safety
    return actor, "ANN" if name == "ann" else "distilled student (ANN)", safety


def run_rollout(cfg: DictConfig, default_dir: Path) -> dict:
    """Animate ``cfg.policy`` on one job; returns the counters and the written files."""
    import torch
    from PIL import Image

    from sdqn_torchrl.animation import animate_policy
    from sdqn_torchrl.envs import WarehouseLayout, write_gif
    from sdqn_torchrl.envs.render import write_mp4
    from sdqn_torchrl.training.env_factory import make_env

    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    torch.manual_seed(cfg.seed)
    layout = WarehouseLayout.load(cfg.env.layout)
    policy, title, safety = build_policy(cfg, layout)
    from sdqn_torchrl.streams import eval_stream

    # default: a job of the test stream (watching decides nothing, like the reported numbers)
    test_seed, _ = eval_stream(cfg, "test")
    job_seed = test_seed if cfg.rollout.job_seed is None else cfg.rollout.job_seed
    env = make_env(
        cfg,
        1,
        seed=int(job_seed),
        collision_limit=False,
        shaping=False,
        safety_filter=safety,
        max_steps=cfg.eval.max_steps,
    )
    if safety:
        title += f" + safety filter ({cfg.eval.safety_fallback})"
    title += f", {cfg.env.num_agvs} AGV" + ("s" if cfg.env.num_agvs > 1 else "")
    steps = int(cfg.rollout.steps) or int(cfg.eval.max_steps)
    anim = animate_policy(
        env,
        policy,
        steps,
        every=int(cfg.rollout.every),
        title=title,
        cell_pixels=int(cfg.rollout.cell_pixels) or None,
    )
    stem = Path(cfg.rollout.out) if cfg.rollout.out else default_dir / f"rollout_{cfg.policy}"
    stem.parent.mkdir(parents=True, exist_ok=True)
    files = {"gif": str(write_gif(anim.frames, stem.with_suffix(".gif"), fps=cfg.rollout.fps))}
    png = stem.with_suffix(".png")
    Image.fromarray(anim.frames[int(cfg.rollout.png_step)]).save(png)
    files["png"] = str(png)
    if cfg.rollout.mp4:
        mp4 = write_mp4(anim.frames, stem.with_suffix(".mp4"), fps=cfg.rollout.fps)
        files["mp4"] = str(mp4) if mp4 else "skipped: pip install imageio-ffmpeg for MP4"
    result = {"policy": title, "job_seed": int(job_seed), **anim.summary(), "files": files}
    return result


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="config")
@user_errors("sdqn-rollout")
def main(cfg: DictConfig) -> None:
    default_dir = Path(cfg.source).resolve() if cfg.source else output_dir()
    if cfg.policy == "ann" and not cfg.source:
        # the schema's default policy is "ann" (sdqn-eval); without a run directory the only
        # thing to watch is a planner
        cfg.policy = "planner"
    if cfg.source and cfg.policy != "planner" and Path(cfg.source).is_dir():
        from sdqn_torchrl.config import compose_run_config

        # before the layout and the env are built: they are the run's
        compose_run_config(cfg, Path(cfg.source))
    print(json.dumps(run_rollout(cfg, default_dir), indent=2))


if __name__ == "__main__":
    main()
