"""Where does a greedy policy get stuck? Replays one evaluation job and prints the steps around
the first repeated state within a leg (what ``evaluate_policy`` stops a job for).

Run: ``python benchmarks/trace_stuck_job.py --policy runs/<run>/policy.pt --experiment guided_1agv
--stream test --job 4`` (1 AGV: the AGV's position, target, phase, action and Q-values).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

CONF = Path(__file__).resolve().parents[1] / "conf"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="a policy.pt of sdqn-train")
    parser.add_argument("--experiment", default="guided_1agv")
    parser.add_argument("--stream", default="test", choices=["validation", "test"])
    parser.add_argument("--job", type=int, default=0, help="index of the job in the stream")
    parser.add_argument("--steps", type=int, default=8000)
    args = parser.parse_args()
    from hydra import compose, initialize_config_dir

    from sdqn_torchrl.config import register_configs
    from sdqn_torchrl.training.dqn import build_qnet, make_qvalue_actor
    from sdqn_torchrl.training.env_factory import make_eval_env, observation_channels

    torch.set_num_threads(1)
    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"experiment={args.experiment}"])
    env = make_eval_env(cfg, stream=args.stream)
    layout = env.base_env.layout
    net = build_qnet(cfg, observation_channels(cfg), cfg.env.num_actions, layout.shape)
    net.load_state_dict(torch.load(args.policy)["state_dict"])
    actor = make_qvalue_actor(net, cfg.env.num_actions)
    env.set_seed(env.job_stream[1])
    td = env.reset()
    j, trace, seen = args.job, [], {}
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for t in range(args.steps):
            td = actor(td)
            row = (
                t,
                tuple(td["agents", "position"][j, 0].tolist()),
                tuple(td["agents", "target"][j, 0].tolist()),
                int(td["agents", "phase"][j, 0]),
                int(td["agents", "action"][j, 0]),
                [round(v, 2) for v in td["agents", "action_value"][j, 0].tolist()],
                int(td["pods_returned"][j].reshape(-1)[0]),
            )
            trace.append(row)
            key = (row[1], trace[-2][1] if t else None, row[3], row[6])
            if key in seen:
                print(
                    f"job {j}: state of step {seen[key]} repeats at step {t} (pods returned {row[6]})"
                )
                print("step, position, target, phase, action (0 up 1 right 2 down 3 left), Q")
                for r in trace[max(0, seen[key] - 4) :]:
                    print(*r)
                return
            seen[key] = t
            td = step_mdp(env.step(td), exclude_action=True)
            if row[6] >= layout.num_pods:
                print(f"job {j}: finished at step {t}")
                return
    print(f"job {j}: no repeated state in {args.steps} steps")


if __name__ == "__main__":
    main()
