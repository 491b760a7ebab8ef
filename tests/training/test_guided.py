"""Guided training: labeller sets, set-valued losses, DAgger through a shield."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from sdqn_torchrl._moves import STAY
from sdqn_torchrl.envs import RMFSEnv
from sdqn_torchrl.modules import PaperQNet, ShortestPathPolicy
from sdqn_torchrl.training.guided import TEACHERS, ExpertLabeller, make_teacher
from sdqn_torchrl.training.imitation import SetImitationLoss, SetMarginLoss, margin_loss


class IndexPriorityPlanner(ShortestPathPolicy):
    """A conflict-free fleet stand-in (shortest path, conflicts by agent index)."""

    def __init__(self, layout):
        super().__init__(layout, detour_prob=0.0)


def labelled_rollout(num_agvs=4, steps=60, seed=0):
    env = RMFSEnv("paper", num_agvs=num_agvs, batch_size=[6], seed=seed)
    teacher = IndexPriorityPlanner(env.layout)
    labeller = ExpertLabeller(env.layout, teacher=teacher)
    td = env.reset()
    out = []
    for _ in range(steps):
        td = labeller(teacher(td))
        out.append(td.clone())
        td = env.step_and_maybe_reset(td)[1]
    return env, torch.stack(out, 1)


def test_fleet_set_contains_the_teacher_action_and_only_equally_good_free_moves():
    env, td = labelled_rollout()
    moves, expert = td["agents", "expert_moves"], td["agents", "expert_action"]
    assert moves.gather(-1, expert.unsqueeze(-1)).all()
    labeller = ExpertLabeller(env.layout, teacher=IndexPriorityPlanner(env.layout))
    pos = td["agents", "position"]
    cells = pos.unsqueeze(-2) + labeller.deltas
    dist = labeller.distance_to_go(td, cells)
    expert_dist = dist.gather(-1, expert.unsqueeze(-1))
    assert (dist[moves] == expert_dist.expand_as(dist)[moves]).all()
    assert td["agents", "action_mask"][moves].all()
    # substituting one agent's alternative into the teacher's joint action collides nowhere
    from sdqn_torchrl._moves import resolve_conflicts

    flat_moves = moves.reshape(-1, *moves.shape[-2:])
    flat_expert = expert.reshape(-1, expert.shape[-1])
    flat_pos = pos.reshape(-1, *pos.shape[-2:])
    deltas = labeller.deltas
    checked = 0
    for e in range(0, flat_moves.shape[0], 7):
        for i in range(flat_moves.shape[1]):
            for a in flat_moves[e, i].nonzero().flatten().tolist():
                joint = flat_expert[e].clone()
                joint[i] = a
                desired = flat_pos[e] + deltas[joint]
                moving = resolve_conflicts(flat_pos[e], desired, joint != STAY)
                assert bool((moving | (joint == STAY)).all()), (e, i, a)
                checked += 1
    assert checked > 100
    # the set is larger than the teacher's pick somewhere (ties exist on the grid)
    assert (moves.sum(-1) > 1).any()


def test_shortest_path_teacher_keeps_the_single_agv_labels():
    env = RMFSEnv("paper", num_agvs=1, batch_size=[3], seed=0)
    td = ExpertLabeller(env.layout)(env.reset())
    sp = ShortestPathPolicy(env.layout, detour_prob=0.0)
    moves = sp.shortest_moves(td)
    torch.testing.assert_close(td["agents", "expert_moves"][..., :4], moves)
    assert "action" not in td["agents"].keys()  # the executed action is left alone


def test_teacher_registry_errors():
    assert {"shortest_path", "pibt"} <= set(TEACHERS)
    with pytest.raises(ValueError, match="algo.teacher"):
        make_teacher("astar", "paper")


def _batch(q, moves, expert=None):
    data = {"action_value": q, "expert_moves": moves}
    if expert is not None:
        data["expert_action"] = expert
    return TensorDict(data, [q.shape[0]])


def test_set_imitation_loss_accepts_any_move_of_the_set():
    net = PaperQNet(5, 5, (16, 16))
    loss = SetImitationLoss(net)
    obs = torch.rand(4, 5, 16, 16)
    moves = torch.tensor(
        [[1, 1, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 0, 1], [0, 0, 0, 0, 0]]
    ).bool()
    td = TensorDict(
        {"observation": obs, "expert_moves": moves, "expert_action": torch.tensor([0, 2, 4, 0])},
        [4],
    )
    out = loss(td)
    logits = net(obs)[:3]
    ref = (logits.logsumexp(-1) - torch.where(moves[:3], logits, -torch.inf).logsumexp(-1)).mean()
    torch.testing.assert_close(out["loss_imitation"], ref)
    greedy = logits.argmax(-1)
    torch.testing.assert_close(out["stay_rate"], (greedy == STAY).float().mean())
    # set_keys: the loss reads renamed entries
    loss.set_keys(expert_moves="labels")
    td.rename_key_("expert_moves", "labels")
    torch.testing.assert_close(loss(td)["loss_imitation"], ref)
    out["loss_imitation"].backward()
    assert net.head[-1].weight.grad is not None if hasattr(net, "head") else True


def test_set_margin_loss():
    q = torch.tensor([[1.0, 0.0, 0.5, -1.0, 0.0], [0.0, 2.0, 0.0, 0.0, 0.0]])
    moves = torch.tensor([[0, 1, 1, 0, 0], [0, 1, 0, 0, 0]]).bool()
    out = SetMarginLoss(None, margin=0.8)(_batch(q, moves))["loss_margin"]
    # row 0: max(1.8, 0, 0.5, -0.2, 0.8) - 0.5 = 1.3; row 1: the set wins by the margin -> 0
    torch.testing.assert_close(out, torch.tensor(0.65))
    torch.testing.assert_close(margin_loss(q, None, 0.8, moves), out)
    # single expert action = a one-element set
    torch.testing.assert_close(
        margin_loss(q, torch.tensor([2, 1]), 0.8), margin_loss(q, None, 0.8, moves & (q > 0.4))
    )
    with pytest.raises(KeyError, match="network"):
        SetMarginLoss(None)(TensorDict({"expert_moves": moves}, [2]))


def test_dagger_through_a_shield_records_heldout_agreement(tmp_path, tiny):
    from sdqn_torchrl.training import train_dqn

    cfg = tiny(
        guided=True,
        demo_frames=128,
        bc_updates=6,
        bc_updates_per_round=2,
        dagger_shield="best_safe",
        bc_stop_on_finish=False,
        init_random_frames=0,
        total_frames=0,
    )
    cfg.env.num_agvs = 2
    cfg.env.num_actions = 5
    cfg.encoder.others_loaded = True
    summary = train_dqn(cfg, tmp_path)
    assert summary["bc_updates"] == 6
    header = (tmp_path / "eval.csv").read_text().splitlines()[0].split(",")
    for key in ("dagger_set", "dagger_exact", "dagger_stay_rate", "teacher_stay_rate"):
        assert key in header
    assert 0.0 <= summary["dagger_set"] <= 1.0 and summary["dagger_exact"] <= summary["dagger_set"]


class _Fixed(TensorDictModuleBase):
    in_keys, out_keys = [("agents", "position")], [("agents", "action")]

    def forward(self, td):
        pos = td["agents", "position"]
        td["agents", "action"] = torch.full(pos.shape[:-1], STAY, dtype=torch.long)
        return td


def test_stay_teacher_labels_stay_only_when_nobody_enters():
    env = RMFSEnv("paper", num_agvs=3, batch_size=[2], seed=1)
    td = ExpertLabeller(env.layout, teacher=_Fixed())(env.reset())
    moves = td["agents", "expert_moves"]
    assert moves[..., STAY].all()  # all stay: nobody enters anybody's cell
    # other moves of equal distance-to-go as staying do not exist on a grid (parity)
    assert not moves[..., :STAY].any()


@pytest.mark.slow
def test_shield_evaluation_reports_override_rates(tmp_path, tiny):
    from sdqn_torchrl.pipeline import stage_evaluate_shields
    from sdqn_torchrl.training import train_dqn

    cfg = tiny(guided=True, demo_frames=64, bc_updates=2, bc_updates_per_round=2, total_frames=0)
    cfg.env.num_agvs = 2
    cfg.env.num_actions = 5
    train_dqn(cfg, tmp_path)
    cfg.eval.max_steps = 60
    data = stage_evaluate_shields(cfg, tmp_path, which=("ann",), shields=("stay", "pibt:25"))
    rows = data["results"]["ann"]
    assert set(rows) == {"stay", "pibt:25"}
    for m in rows.values():
        assert 0.0 <= m["override_rate"] <= 1.0 and m["collisions"] == 0
    assert rows["pibt:25"]["pibt_age_fallback"] == 25
    assert "pibt:25" in (tmp_path / "shields.md").read_text()
    with pytest.raises(ValueError, match="eval.shields"):
        stage_evaluate_shields(cfg, tmp_path, which=("ann",), shields=("astar",))


def test_init_from_warm_starts_the_network(tmp_path, tiny):
    from sdqn_torchrl.training import train_dqn

    cfg = tiny(total_frames=0)
    train_dqn(cfg, tmp_path / "a")
    cfg.algo.init_from = str(tmp_path / "a" / "policy.pt")
    cfg.seed = 1  # another init: only the warm start can make the weights equal
    train_dqn(cfg, tmp_path / "b")
    a = torch.load(tmp_path / "a" / "policy.pt", weights_only=True)["state_dict"]
    b = torch.load(tmp_path / "b" / "policy.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_fleet_mix_gives_each_fleet_size_an_equal_share_of_agent_states(tiny):
    from sdqn_torchrl.training.dagger import fleet_mix_envs, fleet_streams

    assert fleet_mix_envs(16, 8, [1, 2, 4, 8]) == [32, 16, 8, 4]
    assert fleet_mix_envs(4, 2, []) == [4]  # no mix: the run's own envs
    for bad in ([0, 2], [2, 2], [1.5]):
        with pytest.raises(ValueError, match="fleet_mix"):
            fleet_mix_envs(4, 2, bad)
    cfg = tiny(guided=True, dagger_shield="pibt", fleet_mix=[1, 2, 4])
    cfg.env.num_agvs, cfg.env.num_actions = 2, 5
    streams = fleet_streams(cfg, None, "pibt")
    assert [s.num_agvs for s in streams] == [1, 2, 4]
    shapes = [tuple(s.env.reset()["agents", "observation"].shape[:2]) for s in streams]
    assert shapes == [(3, 1), (1, 2), (1, 4)]  # 8 agent-states / 3 sizes each, >= 1 warehouse
    assert cfg.env.num_agvs == 2 and cfg.env.num_envs == 4  # the run's own config is untouched


def test_dagger_on_a_fleet_mix_trains_one_network_on_every_size(tmp_path, tiny):
    from sdqn_torchrl.training import train_dqn

    cfg = tiny(
        guided=True,
        teacher="pibt",
        demo_frames=128,
        bc_updates=4,
        bc_updates_per_round=2,
        dagger_shield="pibt",
        bc_stop_on_finish=False,
        total_frames=0,
        fleet_mix=[1, 2],
    )
    cfg.env.num_agvs, cfg.env.num_actions = 2, 5
    cfg.encoder.others_loaded = True
    summary = train_dqn(cfg, tmp_path)
    assert summary["bc_updates"] == 4
    # 2 rounds x 32 steps x (4 one-AGV + 2 two-AGV warehouses)
    assert summary["frames"] == 2 * 32 * (4 + 2)
