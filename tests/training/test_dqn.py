from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer
from torchrl.objectives import DQNLoss

from sdqn_torchrl.config import TrainConfig
from sdqn_torchrl.modules import PaperQNet
from sdqn_torchrl.training import (
    CheckpointMismatchError,
    agents_to_samples,
    make_env,
    make_qvalue_actor,
    margin_loss,
    train_dqn,
)


def test_prioritized_replay_is_available():
    # raises "SumSegmentTreeFp32 is not available" with a wrong torch/torchrl pair
    rb = TensorDictPrioritizedReplayBuffer(alpha=0.6, beta=0.4, storage=LazyTensorStorage(10))
    rb.extend(TensorDict({"x": torch.arange(4.0), "td_error": torch.ones(4)}, [4]))
    sample = rb.sample(2)
    sample.set("td_error", torch.full((2,), 5.0))
    rb.update_tensordict_priority(sample)


def test_leg_ends_do_not_reset_the_warehouse_in_a_collector():
    cfg = TrainConfig()
    cfg.env.num_envs = 2
    env = make_env(cfg, 2, seed=0, collision_limit=False)
    from sdqn_torchrl.modules import ShortestPathPolicy

    planner = ShortestPathPolicy(env.base_env.layout)
    collector = Collector(env, planner, frames_per_batch=2 * 150, total_frames=2 * 150)
    batch = next(iter(collector))
    collector.shutdown()
    goal = batch["next", "agents", "terminated"].squeeze(-1).squeeze(-1)
    assert goal.any()  # some legs ended ...
    assert not batch["next", "done"].any()  # ... and the episode went on
    # the job progressed through several legs without a reset
    assert batch["next", "pods_returned"][:, -1].max() >= 1
    samples = agents_to_samples(batch)
    assert samples["next", "terminated"].sum() == goal.sum()


def test_dqn_loss_on_agent_samples_stops_bootstrapping_at_leg_ends():
    net = PaperQNet(5, 4)
    actor = make_qvalue_actor(net, 4, multi_agent=False)
    loss = DQNLoss(actor, delay_value=True, double_dqn=True, action_space="categorical")
    loss.make_value_estimator(gamma=0.9)
    obs = (torch.rand(6, 5, 16, 16) < 0.05).float()
    td = TensorDict(
        {
            "observation": obs,
            "action": torch.zeros(6, dtype=torch.int64),
            "next": {
                "observation": obs.flip(0),
                "reward": torch.ones(6, 1),
                "done": torch.tensor([[True]] * 3 + [[False]] * 3),
                "terminated": torch.tensor([[True]] * 3 + [[False]] * 3),
            },
        },
        [6],
    )
    out = loss.value_estimator.value_estimate(td.clone())
    target = out.squeeze(-1)
    assert torch.allclose(target[:3], torch.ones(3))  # terminal: reward only
    assert not torch.allclose(target[3:], torch.ones(3))  # bootstrapped
    value = loss(td)
    assert torch.isfinite(value["loss"])


def test_margin_loss_is_zero_when_expert_action_wins_by_the_margin():
    q = torch.tensor([[2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.1]])
    assert margin_loss(q[:1], torch.tensor([0]), 0.8) == 0
    assert margin_loss(q[1:], torch.tensor([0]), 0.8) > 0


def test_train_dqn_runs_learns_and_writes_artefacts(tmp_path, tiny):
    cfg = tiny()
    before = [p.clone() for p in PaperQNet(5, 4).parameters()]  # same seed, same init
    torch.manual_seed(cfg.seed)
    summary = train_dqn(cfg, tmp_path)
    assert summary["frames"] == 256 and summary["updates"] > 0
    for name in ("eval.csv", "summary.json", "policy.pt", "learning_curve.png", "config.json"):
        assert (tmp_path / name).exists(), name
    assert any((tmp_path / "checkpoints").iterdir())
    weights = torch.load(tmp_path / "policy.pt", weights_only=True)["state_dict"]
    assert weights["net.0.weight"].shape == before[0].shape
    assert not torch.equal(weights["net.0.weight"].contiguous(), before[0])


def test_seeded_runs_are_reproducible(tmp_path, tiny):
    a = train_dqn(tiny(), tmp_path / "a")
    b = train_dqn(tiny(), tmp_path / "b")
    wa = torch.load(tmp_path / "a" / "policy.pt", weights_only=True)["state_dict"]
    wb = torch.load(tmp_path / "b" / "policy.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert a["completion_degree"] == b["completion_degree"] and a["updates"] == b["updates"]


def _weights(path):
    return torch.load(path, weights_only=True)["state_dict"]


def test_resume_continues_the_run(tmp_path, tiny):
    """An interrupted + resumed run against an uninterrupted one of the same config."""

    def config(frames, resume=None):
        cfg = tiny()
        cfg.algo.total_frames = frames
        cfg.eval.every_frames = 96
        cfg.resume = None if resume is None else str(resume)
        return cfg

    whole = train_dqn(config(256), tmp_path / "whole")  # checkpoints at 128 and at the end
    first = train_dqn(config(128), tmp_path / "part")
    assert first["frames"] == 128
    # restore both at frame 128 and stop at once: the interrupted run saved exactly the state the
    # uninterrupted one had there (weights, epsilon, global RNG, evaluation schedule)
    states = {}
    for name in ("part", "whole"):
        source = tmp_path / name / "checkpoints"
        at_128 = next(p for p in sorted(source.iterdir()) if p.name.endswith("000000000128"))
        restored = train_dqn(config(128, resume=at_128), tmp_path / f"restored_{name}")
        states[name] = (
            restored,
            _weights(tmp_path / f"restored_{name}" / "policy.pt"),
            torch.random.get_rng_state(),
        )
    (a, wa, rng_a), (b, wb, rng_b) = states["part"], states["whole"]
    assert a["frames"] == b["frames"] == 128 and a["updates"] == b["updates"]
    assert a["epsilon"] == b["epsilon"] and a["next_eval"] == b["next_eval"] == 160
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    assert torch.equal(rng_a, rng_b)
    # continuing the interrupted run reaches the uninterrupted one's counters and schedule
    second = train_dqn(config(256, resume=tmp_path / "part"), tmp_path / "part")
    assert (second["frames"], second["updates"]) == (whole["frames"], whole["updates"])
    assert second["epsilon"] == whole["epsilon"] and second["next_eval"] == whole["next_eval"]

    def eval_frames(run):
        rows = (tmp_path / run / "eval.csv").read_text().strip().splitlines()[1:]
        return [int(r.split(",")[0]) for r in rows]

    # the uninterrupted run's schedule, plus the 128-frame run's own final evaluation: it is in
    # that run's final checkpoint, and a resume loses nothing already written
    assert eval_frames("whole") == [64, 192, 256]
    assert eval_frames("part") == [64, 128, 192, 256]


def test_resume_refuses_another_architecture(tmp_path, tiny):
    cfg = tiny()
    cfg.algo.total_frames = 64
    train_dqn(cfg, tmp_path)
    other = tiny()
    other.env.num_actions = 5
    other.resume = str(tmp_path)
    with pytest.raises(
        CheckpointMismatchError, match="num_actions: checkpoint has 4, this run has 5"
    ):
        train_dqn(other, tmp_path / "other")


def test_resume_refuses_a_changed_experiment_but_extends_the_budget(tmp_path, tiny):
    """Continuing a CL=1 run with another collision limit (say, an experiment preset's own
    default) would silently train a different experiment into the same eval.csv."""
    cfg = tiny()
    cfg.algo.total_frames = 128
    cfg.collision.limit = 1
    train_dqn(cfg, tmp_path)
    other = tiny()
    other.algo.total_frames = 256  # a larger budget is what a resume is for
    other.collision.limit = 40
    other.resume = str(tmp_path)
    with pytest.raises(
        CheckpointMismatchError, match="collision.limit: the run has 1, this resume 40"
    ):
        train_dqn(other, tmp_path)
    # nothing was written by the refused resume: the run continues with its own settings
    assert json.loads((tmp_path / "config.json").read_text())["collision"]["limit"] == 1
    same = tiny()
    same.algo.total_frames = 256
    same.collision.limit = 1
    same.eval.every_frames = 64  # when to evaluate may change
    same.resume = str(tmp_path)
    summary = train_dqn(same, tmp_path)
    assert summary["frames"] == 256
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["algo"]["total_frames"] == 256 and saved["collision"]["limit"] == 1
    # a deliberate change is allowed when named
    tuned = tiny()
    tuned.algo.total_frames = 320
    tuned.collision.limit = 1
    tuned.algo.lr = 1e-5
    tuned.resume = str(tmp_path)
    with pytest.raises(CheckpointMismatchError, match="resume_allow=\\[algo.lr\\]"):
        train_dqn(tuned, tmp_path)
    tuned.resume_allow = ["algo.lr"]
    assert train_dqn(tuned, tmp_path)["frames"] == 320


def test_resume_from_garbage_is_a_clear_error(tmp_path, tiny):
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "checkpoint-000000000064").mkdir()
    (tmp_path / "checkpoints" / "checkpoint-000000000064" / "manifest.json").write_text("{oops")
    cfg = tiny()
    cfg.resume = str(tmp_path)
    with pytest.raises(CheckpointMismatchError):
        train_dqn(cfg, tmp_path / "new")


def test_guided_training_labels_states_with_the_planner(tmp_path, tiny):
    cfg = tiny(
        guided=True,
        demo_frames=64,
        bc_updates=4,
        bc_updates_per_round=2,
        margin_weight=1.0,
        init_random_frames=0,
    )
    cfg.encoder.pod_map = True
    summary = train_dqn(cfg, tmp_path)
    assert summary["bc_updates"] == 4
    rows = (tmp_path / "eval.csv").read_text()
    assert "bc_accuracy" in rows
    assert json.loads((tmp_path / "config.json").read_text())["algo"]["guided"] is True


def test_eval_log_keeps_every_column_in_the_newest_rows_order(tmp_path):
    import csv

    from sdqn_torchrl.training.dqn import _write_eval

    # a resumed run: the restored row came back key-sorted and lacks a newer column
    restored = {"completion_degree": 0.5, "frames": 100, "updates": 2}
    newest = {"frames": 200, "updates": 4, "completion_degree": 0.75, "legs_completed": 9.0}
    _write_eval(tmp_path, [restored, newest])
    with (tmp_path / "eval.csv").open() as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    assert reader.fieldnames == ["frames", "updates", "completion_degree", "legs_completed"]
    assert rows[0]["frames"] == "100" and rows[0]["legs_completed"] == ""
    assert rows[1]["completion_degree"] == "0.75"


def test_dqn_target_bootstraps_through_a_collision_limit_truncation():
    from sdqn_torchrl.training.dqn import build_dqn_objective

    cfg = TrainConfig()
    cfg.env.num_agvs = 2
    cfg.collision.limit = 0
    env = make_env(cfg, 1, seed=0)
    td = env.reset()
    mask = td["agents", "action_mask"]
    blocked = (~mask).float().argmax(-1)
    td["agents", "action"] = torch.stack([blocked[:, 0], torch.full_like(blocked[:, 0], 4)], -1)
    step = env.step(td)
    assert step["next", "done"].all()
    samples = agents_to_samples(step)
    assert samples["next", "done"].all()
    assert not samples["next", "terminated"].any()  # both AGVs bootstrap
    net = PaperQNet(5, 5)
    loss, _, _ = build_dqn_objective(cfg.algo, make_qvalue_actor(net, 5, multi_agent=False))
    boot = loss(samples.clone())["loss"]
    cut = samples.clone()
    cut["next", "terminated"] = torch.ones_like(cut["next", "terminated"])
    # the truncated transition's target includes gamma * Q_target(next): it differs from a cut one
    assert not torch.allclose(boot, loss(cut)["loss"])


def test_resume_during_behaviour_cloning_restores_its_state(tmp_path, tiny):
    import signal

    from torchrl.checkpoint import Checkpoint

    def config(resume=None):
        cfg = tiny(guided=True, demo_frames=64, bc_updates=4, bc_updates_per_round=2)
        cfg.encoder.pod_map = True
        cfg.eval.every_frames = 64  # an evaluation after every DAgger round
        cfg.resume = None if resume is None else str(resume)
        return cfg

    # interrupted (SIGINT) after the first round, during behaviour cloning
    part = train_dqn(config(), tmp_path, on_eval=lambda row: signal.raise_signal(signal.SIGINT))
    assert part["interrupted"] and part["bc_updates"] == 2
    last = sorted((tmp_path / "checkpoints").iterdir())[-1]
    opt = torch.optim.Adam(PaperQNet(6, 4).parameters())
    run_state: dict = {}
    Checkpoint(bc_optimizer=opt, run_state=run_state).load(
        last, components={"bc_optimizer", "run_state"}
    )
    # the BC optimizer (2 Adam steps) and the DAgger round counter are in the checkpoint
    assert run_state["phase"] == "bc" and run_state["dagger_rounds"] == 1
    assert all(int(s["step"]) == 2 for s in opt.state_dict()["state"].values())
    # resuming finishes behaviour cloning where it stopped: 2 more updates, then RL
    whole = train_dqn(config(resume=tmp_path), tmp_path)
    assert whole["bc_updates"] == 4 and not whole["interrupted"]
    assert whole["frames"] == json.loads((tmp_path / "summary.json").read_text())["frames"]


def test_checkpoint_during_behaviour_cloning_with_save_buffer(tmp_path, tiny):
    """save_buffer=true: the DQN replay buffer is still empty while behaviour cloning runs."""
    import signal

    def config(resume=None):
        cfg = tiny(guided=True, demo_frames=64, bc_updates=4, bc_updates_per_round=2)
        cfg.encoder.pod_map = True
        cfg.eval.every_frames = 64
        cfg.save_buffer = True
        cfg.resume = None if resume is None else str(resume)
        return cfg

    part = train_dqn(config(), tmp_path, on_eval=lambda row: signal.raise_signal(signal.SIGINT))
    assert part["interrupted"] and part["bc_updates"] == 2
    whole = train_dqn(config(resume=tmp_path), tmp_path)
    assert whole["bc_updates"] == 4 and not whole["interrupted"]


def _eval_frames(run_dir):
    import csv

    with (run_dir / "eval.csv").open() as f:
        return [int(row["frames"]) for row in csv.DictReader(f)]


def _checkpointed_rows(run_dir):
    from torchrl.checkpoint import Checkpoint

    from sdqn_torchrl.training.checkpointing import resolve_resume

    run_state: dict = {}
    Checkpoint(run_state=run_state).load(resolve_resume(run_dir), components={"run_state"})
    return [int(row["frames"]) for row in run_state["eval_rows"]]


def test_the_final_checkpoint_holds_the_final_evaluation(tmp_path, tiny):
    """The last rotated save and the end of the run fall on one step (256): the final
    checkpoint must still be written after the final evaluation, or a resume loses that row."""
    cfg = tiny()
    cfg.eval.every_frames = 96
    train_dqn(cfg, tmp_path)
    assert _eval_frames(tmp_path) == [64, 192, 256]
    assert _checkpointed_rows(tmp_path) == [64, 192, 256]
    # resuming the finished run (e.g. a requeued cluster job) changes no row
    cfg.resume = str(tmp_path)
    again = train_dqn(cfg, tmp_path)
    assert _eval_frames(tmp_path) == [64, 192, 256] and again["frames"] == 256


def test_a_crash_after_the_final_evaluation_resumes_to_the_uninterrupted_rows(tmp_path, tiny):
    """Killed after the final evaluation was written, before the final checkpoint."""

    def config(resume=None):
        cfg = tiny()
        cfg.eval.every_frames = 96
        cfg.resume = None if resume is None else str(resume)
        return cfg

    train_dqn(config(), tmp_path / "whole")

    def crash(row):
        if row["frames"] == 256:
            raise KeyboardInterrupt  # stands in for SIGKILL: no checkpoint after this row

    with pytest.raises(KeyboardInterrupt):
        train_dqn(config(), tmp_path / "part", on_eval=crash)
    assert _eval_frames(tmp_path / "part") == [64, 192, 256]  # written before the crash
    train_dqn(config(resume=tmp_path / "part"), tmp_path / "part")
    assert _eval_frames(tmp_path / "part") == _eval_frames(tmp_path / "whole") == [64, 192, 256]
    assert _checkpointed_rows(tmp_path / "part") == [64, 192, 256]


def test_resume_rewrites_eval_csv_to_the_checkpointed_rows(tmp_path, tiny):
    """Rows evaluated after the checkpoint a run resumes from are dropped at once (they are
    evaluated again), even when the resumed run evaluates nothing more."""
    cfg = tiny()
    cfg.eval.every_frames = 96
    train_dqn(cfg, tmp_path)
    # an eval.csv with a row the checkpoint does not hold (e.g. written by a run in the same
    # directory that was killed before its next checkpoint)
    with (tmp_path / "eval.csv").open("a") as f:
        f.write("999," + ",".join([""] * 17) + "\n")
    cfg.resume = str(tmp_path)
    train_dqn(cfg, tmp_path)
    assert _eval_frames(tmp_path) == [64, 192, 256]


def _logged_steps(run_dir):
    return {
        str(p.relative_to(run_dir / "logs")): [
            int(line.split(",")[0]) for line in p.read_text().split()
        ]
        for p in sorted((run_dir / "logs").rglob("*.csv"))
    }


def test_a_crash_between_checkpoints_leaves_no_duplicated_logged_scalars(tmp_path, tiny):
    """The csv logger appends: rows logged after the checkpoint a run resumes from would be
    logged a second time. Resume cuts each file back to its length at that checkpoint."""

    def config(resume=None):
        cfg = tiny()
        cfg.logger.backend = "csv"
        cfg.eval.every_frames = 64
        cfg.resume = None if resume is None else str(resume)
        return cfg

    train_dqn(config(), tmp_path / "whole")

    def crash(row):
        if row["frames"] == 192:  # after the checkpoint at 128, before the one at 256
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_dqn(config(), tmp_path / "part", on_eval=crash)
    train_dqn(config(resume=tmp_path / "part"), tmp_path / "part")
    whole, part = _logged_steps(tmp_path / "whole"), _logged_steps(tmp_path / "part")
    assert any("eval" in name for name in whole) and any("train" in name for name in whole)
    assert part == whole
    assert _eval_frames(tmp_path / "part") == _eval_frames(tmp_path / "whole")


def test_a_fresh_start_in_a_directory_with_checkpoints_is_refused(tmp_path, tiny):
    """Its checkpoints would rotate in among the earlier run's, and a later resume= would
    continue the earlier run (the kill loop once failed that way)."""
    train_dqn(tiny(), tmp_path)
    with pytest.raises(CheckpointMismatchError, match=r"already holds checkpoints.*resume="):
        train_dqn(tiny(), tmp_path)


def test_a_fresh_start_after_a_kill_before_the_first_checkpoint_logs_afresh(tmp_path, tiny):
    def config():
        cfg = tiny()
        cfg.logger.backend = "csv"
        cfg.eval.every_frames = 64
        return cfg

    def crash(row):
        raise KeyboardInterrupt  # at the first evaluation (64), before the checkpoint at 128

    with pytest.raises(KeyboardInterrupt):
        train_dqn(config(), tmp_path / "part", on_eval=crash)
    assert not (tmp_path / "part" / "checkpoints").is_dir() or not any(
        p.name.startswith("checkpoint-") for p in (tmp_path / "part" / "checkpoints").iterdir()
    )
    assert _logged_steps(tmp_path / "part")  # it logged something
    train_dqn(config(), tmp_path / "part")  # no checkpoint to resume: start again
    train_dqn(config(), tmp_path / "whole")
    assert _logged_steps(tmp_path / "part") == _logged_steps(tmp_path / "whole")


class _ScriptedScores:
    """Stands in for ``evaluate_policy``: the validation scores of a scripted run, in order
    (the last one repeats), so keep-best is tested without a network that finishes jobs."""

    def __init__(self, scores):
        self.scores = list(scores)
        self.calls = 0

    def __call__(self, env, actor, **kwargs):
        completion, length = self.scores[min(self.calls, len(self.scores) - 1)]
        self.calls += 1

        class _Metrics:
            def summary(self):
                return {
                    "jobs": 1,
                    "completion_degree": completion,
                    "finished_fraction": float(completion == 1.0),
                    "action_length": length,
                }

        return _Metrics()


def _weights(path):
    return torch.load(path, weights_only=True)["state_dict"]


def _equal(a, b):
    return all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize(
    "scores, kept_initial",
    [
        # the start finishes every validation job; fine-tuning makes it longer, then breaks it
        ([(1.0, 3600.0), (1.0, 3700.0), (0.4, float("nan"))], True),
        # fine-tuning shortens the finished jobs: that evaluation's weights are kept instead
        ([(1.0, 3600.0), (1.0, 3500.0), (1.0, 3650.0)], False),
    ],
)
def test_finetuning_a_network_that_finishes_the_validation_jobs_keeps_it_unless_beaten(
    tmp_path, tiny, monkeypatch, scores, kept_initial
):
    from sdqn_torchrl.training import loop
    from sdqn_torchrl.training.policy_files import load_qnet, trained_ann_path

    start = tmp_path / "start"
    train_dqn(tiny(total_frames=0), start)  # the network to fine-tune
    scripted = _ScriptedScores(scores)
    monkeypatch.setattr(loop, "evaluate_policy", scripted)  # the run skeleton's evaluation
    cfg = tiny(init_from=str(start / "policy.pt"), lr=1.0, init_random_frames=0)
    cfg.eval.every_frames = 64
    run = tmp_path / "finetune"
    train_dqn(cfg, run)
    rows = (run / "eval.csv").read_text().splitlines()
    assert rows[1].startswith("0,0,")  # scored before the first fine-tuning update
    assert scripted.calls == len(rows) - 1 >= 3
    initial, last, best = _weights(start / "policy.pt"), _weights(run / "policy.pt"), None
    best = _weights(run / "policy_best.pt")
    assert not _equal(last, initial)  # lr=1.0 moved the weights
    assert _equal(best, initial) is kept_initial
    kept = torch.load(run / "policy_best.pt", weights_only=True)["eval"]
    assert kept["action_length"] == (3600.0 if kept_initial else 3500.0)
    # and that is what every later stage reads by default
    cfg.env.num_actions = 4
    net = load_qnet(cfg, trained_ann_path(cfg, run))
    assert _equal(net.state_dict(), best)


def test_behaviour_cloning_hands_the_cloned_weights_to_the_target_network(
    tmp_path, tiny, monkeypatch
):
    from sdqn_torchrl.training import dqn

    synced = []
    real = dqn.sync_target
    monkeypatch.setattr(dqn, "sync_target", lambda updater: synced.append(real(updater)))
    cfg = tiny(guided=True, demo_frames=64, bc_updates=2, bc_updates_per_round=2)
    cfg.algo.init_random_frames = 0
    train_dqn(cfg, tmp_path)
    assert len(synced) == 1


def test_sync_target_copies_the_online_weights():
    from types import SimpleNamespace

    from sdqn_torchrl.training.dqn import build_dqn_objective, sync_target

    algo = SimpleNamespace(
        loss_function="smooth_l1", gamma=0.95, target_update="hard", hard_update_interval=300
    )
    algo.tau, algo.lr = 0.005, 1e-4
    net = PaperQNet(5, 5, (16, 16))
    loss, updater, _ = build_dqn_objective(algo, make_qvalue_actor(net, 5, multi_agent=False))
    with torch.no_grad():
        for p in net.parameters():
            p.add_(1.0)
    online = loss.value_network_params.flatten_keys()
    target = loss.target_value_network_params.flatten_keys()
    assert not all(torch.equal(online[k], target[k]) for k in online.keys())
    sync_target(updater)
    target = loss.target_value_network_params.flatten_keys()
    assert all(torch.equal(online[k], target[k]) for k in online.keys())


def test_ddqn_after_behaviour_cloning_cannot_end_worse_than_the_hand_over(
    tmp_path, tiny, monkeypatch
):
    from sdqn_torchrl.training import loop

    # BC hands over once every validation job finishes; DDQN fine-tuning then does worse
    scores = [(0.5, float("nan")), (1.0, 3600.0), (1.0, 3900.0), (0.2, float("nan"))]

    def run(name, total_frames):
        monkeypatch.setattr(loop, "evaluate_policy", _ScriptedScores(scores))
        cfg = tiny(guided=True, demo_frames=64, bc_updates=4, bc_updates_per_round=2, lr=1.0)
        cfg.algo.bc_stop_on_finish = True
        cfg.algo.init_random_frames = 0
        cfg.algo.total_frames = total_frames
        cfg.eval.every_frames = 64
        train_dqn(cfg, tmp_path / name)
        return tmp_path / name

    cloned = run("bc_only", 0)  # the same seed up to the hand-over: the cloned weights
    tuned = run("bc_then_ddqn", 512)
    hand_over = _weights(cloned / "policy.pt")
    assert _equal(_weights(tuned / "policy_best.pt"), hand_over)
    assert not _equal(_weights(tuned / "policy.pt"), hand_over)  # fine-tuning did move them
    kept = torch.load(tuned / "policy_best.pt", weights_only=True)["eval"]
    assert kept["updates"] == 0 and kept["action_length"] == 3600.0


def test_flat_qvalue_actor_matches_torchrls_qvalue_actor_in_the_loss():
    """The loss's value network: same outputs, loss, gradients and checkpoint keys as
    torchrl's ``QValueActor`` (only the dispatch is skipped)."""
    from torchrl.data import Categorical
    from torchrl.modules import QValueActor

    from sdqn_torchrl.training.dqn import FlatQValueActor, build_dqn_objective

    torch.manual_seed(0)
    net = PaperQNet(5, 4)
    obs = (torch.rand(8, 5, 16, 16) < 0.1).float()
    td = TensorDict(
        {
            "observation": obs,
            "action": torch.randint(4, (8,)),
            "next": {
                "observation": obs.flip(0),
                "reward": torch.rand(8, 1),
                "done": torch.zeros(8, 1, dtype=torch.bool),
                "terminated": torch.zeros(8, 1, dtype=torch.bool),
            },
        },
        [8],
    )
    ref = QValueActor(net, in_keys=["observation"], spec=Categorical(4), action_space="categorical")
    flat = make_qvalue_actor(net, 4, multi_agent=False)
    assert isinstance(flat, FlatQValueActor)
    a, b = ref(td.clone()), flat(td.clone())
    for key in ("action", "action_value", "chosen_action_value"):
        assert torch.equal(a[key], b[key]), key
    cfg = TrainConfig()
    losses = [build_dqn_objective(cfg.algo, actor)[0] for actor in (ref, flat)]
    assert list(losses[0].state_dict()) == list(losses[1].state_dict())
    values = [loss(td.clone())["loss"] for loss in losses]
    assert torch.equal(values[0], values[1])
    grads = [torch.autograd.grad(v, list(net.parameters())) for v in values]
    assert all(torch.equal(x, y) for x, y in zip(*grads))
