"""Plan2Explore (exploration.py): the disagreement reward, the ensemble, its targets and training
pairs, which actor acts when, the checkpoint, and a tiny maze run that trains, logs and resumes."""

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from gymnasium import spaces

import dreamer
import exploration
import tools
from tests import synthetic  # noqa: F401  (registers PushRight-v0)
from tests.test_training import PUSH_RIGHT, read_metrics

CPU = torch.device("cpu")


def p2e_config(*extra, blocks=("tiny", "plan2explore")):
    return tools.load_config(list(blocks), [*PUSH_RIGHT, "--logdir", "unused", *extra])


def push_right_spaces():
    env = synthetic.PushRight()
    return env.observation_space, env.action_space


def push_right_batch(seed=0, batch=4, length=16, first_at=(0,)):
    rng = np.random.default_rng(seed)
    is_first = np.zeros((batch, length), np.float32)
    is_first[:, list(first_at)] = 1.0
    return {
        "position": rng.uniform(-1, 1, (batch, length, 1)).astype(np.float32),
        "action": rng.uniform(-1, 1, (batch, length, 1)).astype(np.float32),
        "reward": rng.standard_normal((batch, length)).astype(np.float32),
        "is_first": is_first,
        "is_last": np.zeros((batch, length), np.float32),
        "is_terminal": np.zeros((batch, length), np.float32),
    }


def make_agent(config, seed=0):
    torch.manual_seed(seed)
    return dreamer.Dreamer(*push_right_spaces(), config, CPU)


# --------------------------------------------------------------------------- the reward


def test_disagreement_by_hand():
    # Three members, one state, two target dimensions: [1, 2, 3] has std 1, [0, 0, 6] std sqrt(12).
    preds = torch.tensor([[[1.0, 0.0]], [[2.0, 0.0]], [[3.0, 6.0]]])  # [M=3, N=1, D=2]
    expected = (1.0 + math.sqrt(12.0)) / 2.0
    spread = exploration.disagreement(preds, log=False)
    assert spread.shape == (1, 1)
    assert spread.item() == pytest.approx(expected, rel=1e-6)
    assert torch.allclose(spread, torch.std(preds, 0).mean(-1, keepdim=True))
    assert exploration.disagreement(preds, log=True).item() == pytest.approx(math.log(expected), rel=1e-6)
    agree = torch.ones(5, 3, 4) * torch.randn(1, 3, 4)  # every member says the same
    assert torch.equal(exploration.disagreement(agree, log=False), torch.zeros(3, 1))
    assert torch.isfinite(exploration.disagreement(agree, log=True)).all()


def test_disagreement_matches_torch_std_with_its_gradient():
    # The member-by-member pass must be torch.std(0) itself, forward and backward (the actor's
    # gradient reaches the features through it under imag_gradient: dynamics).
    preds = torch.randn(10, 3, 4, 6, dtype=torch.float64, requires_grad=True)
    ours = exploration.disagreement(preds, log=False)
    theirs = preds.std(0).mean(-1, keepdim=True)
    assert ours.dtype == torch.float32 and ours.shape == (3, 4, 1)
    assert torch.allclose(ours.double(), theirs, rtol=1e-5)
    assert torch.autograd.gradcheck(
        lambda x: exploration.disagreement(x.float(), log=True).double(), (preds,), eps=1e-3, atol=1e-3
    )
    (grad_ours,) = torch.autograd.grad(ours.sum(), preds)
    (grad_theirs,) = torch.autograd.grad(theirs.sum(), preds)
    assert torch.allclose(grad_ours, grad_theirs, rtol=1e-4, atol=1e-6)


def member_forward(ensemble, m, x, norm):
    """Member m of the ensemble as a plain loop of matmuls: the reference for the batched forward."""
    hidden = x
    for i, weight in enumerate(ensemble.weights):
        hidden = hidden @ weight[m]
        if norm:
            hidden = (
                F.layer_norm(hidden, hidden.shape[-1:], eps=1e-3) * ensemble.norm_scale[i][m, 0]
                + ensemble.norm_shift[i][m, 0]
            )
        else:
            hidden = hidden + ensemble.biases[i][m, 0]
        hidden = F.silu(hidden)
    return hidden @ ensemble.out_weight[m] + ensemble.out_bias[m, 0]


@pytest.mark.parametrize("norm", [True, False])
@pytest.mark.parametrize("layers", [0, 1, 3])
def test_batched_ensemble_is_m_independent_mlps(norm, layers):
    torch.manual_seed(0)
    ensemble = exploration.Ensemble(4, 6, 5, layers, 8, "SiLU", norm)
    with torch.no_grad():  # non-trivial norm parameters and biases
        for p in ensemble.parameters():
            p.add_(0.1 * torch.randn_like(p))
    x = torch.randn(3, 7, 6)
    out = ensemble(x)
    assert out.shape == (4, 3, 7, 5)
    for m in range(4):
        assert torch.allclose(out[m], member_forward(ensemble, m, x, norm), atol=1e-5)
    assert not torch.allclose(out[0], out[1])  # members are drawn independently


def test_intrinsic_reward_is_zero_when_heads_agree_and_grows_with_disagreement():
    config = p2e_config("--disag_log", "False", "--disag_models", "5")
    agent = make_agent(config)
    p2e = agent.explorer
    feats = torch.randn(3, 4, agent.world_model.rssm.feat_dim)  # [H, N, F]
    actions = torch.zeros(3, 4, agent.action_dim)
    with torch.no_grad():
        for p in p2e.ensemble.parameters():
            p.copy_(p[:1].clone().expand_as(p))  # identical members
        assert torch.equal(p2e.reward(feats, actions), torch.zeros(3, 4, 1))
        p2e.ensemble.out_weight[2].add_(0.5 * torch.randn_like(p2e.ensemble.out_weight[2]))
        small = p2e.reward(feats, actions)
        p2e.ensemble.out_weight[3].add_(2.0 * torch.randn_like(p2e.ensemble.out_weight[3]))
        large = p2e.reward(feats, actions)
        preds = torch.stack([member_forward(p2e.ensemble, m, feats, True) for m in range(5)])
    assert small.shape == (3, 4, 1) and (small > 0).all()
    assert (large > small).all()
    assert torch.allclose(large, torch.std(preds, 0).mean(-1, keepdim=True), atol=1e-5)


def test_reward_scales_and_log():
    agent = make_agent(p2e_config("--expl_intr_scale", "2.0", "--expl_extr_scale", "0.5"))
    p2e = agent.explorer
    feats = torch.randn(3, 4, agent.world_model.rssm.feat_dim)
    with torch.no_grad():
        reward = p2e.reward(feats, torch.zeros(3, 4, 1))
        spread = torch.std(p2e.ensemble(feats), 0).mean(-1, keepdim=True)
        extrinsic = agent.world_model.heads["reward"](feats).mode()
    assert torch.allclose(reward, 2.0 * torch.log(spread) + 0.5 * extrinsic, atol=1e-5)


def test_reward_fn_replaces_the_reward_head_and_the_base_path_is_unchanged():
    config = p2e_config(blocks=("tiny",))
    agent = make_agent(config)
    post, _ = agent.world_model.train_step(agent.world_model.preprocess(agent.to_tensors(push_right_batch())))
    losses, norm_state = {}, {k: v.clone() for k, v in agent.behavior.return_norm.state_dict().items()}
    for name, reward_fn in [
        ("base", None),
        ("head", lambda f, a: agent.world_model.heads["reward"](f).mode()),
        ("const", lambda f, a: torch.full((*f.shape[:2], 1), 3.0)),
    ]:
        torch.manual_seed(1)
        agent.behavior.return_norm.load_state_dict(norm_state)
        losses[name] = agent.behavior.loss(agent.world_model, post, reward_fn)
    assert torch.equal(losses["base"][0], losses["head"][0]) and torch.equal(losses["base"][1], losses["head"][1])
    assert losses["const"][2]["imag_reward"].item() == pytest.approx(3.0)
    assert not torch.equal(losses["base"][0], losses["const"][0])
    # greedy keeps its exact checkpoint layout: no exploration modules or optimisers
    assert not any(k.startswith("explorer") for k in agent.state_dict())
    assert set(agent.optimizer_state()) == {"model", "actor", "critic"}


# --------------------------------------------------------------------------- targets and pairs


@pytest.mark.parametrize("discrete, stoch", [(4, 16), (0, 4)])  # tiny: dyn_stoch 4, dyn_discrete 4, deter 32
@pytest.mark.parametrize("image", [False, True])
def test_target_sizes(discrete, stoch, image):
    extra = ["--dyn_discrete", str(discrete)]
    if image:  # a 64x64 image through the tiny CNN (depth 4 doubling to 32 channels at 4x4): 512
        extra += [
            "--encoder.mlp_keys",
            "$^",
            "--encoder.cnn_keys",
            "image",
            "--decoder.mlp_keys",
            "$^",
            "--decoder.cnn_keys",
            "image",
        ]
        obs_space = spaces.Dict({"image": spaces.Box(0, 255, (64, 64, 3), np.uint8)})
    else:  # the position through the tiny MLP encoder: mlp_units 32
        obs_space = push_right_spaces()[0]
    embed = 512 if image else 32
    expected = {"stoch": stoch, "deter": 32, "embed": embed, "feat": stoch + 32}
    for target, size in expected.items():
        config = p2e_config(*extra, "--disag_target", target)
        torch.manual_seed(0)
        agent = dreamer.Dreamer(obs_space, push_right_spaces()[1], config, CPU)
        p2e = agent.explorer
        assert p2e.target_dim == size and p2e.ensemble.out_dim == size, target
        assert p2e.ensemble.in_dim == stoch + 32
        batch = push_right_batch()
        if image:
            del batch["position"]
            batch["image"] = np.random.default_rng(0).integers(0, 256, (4, 16, 64, 64, 3), dtype=np.uint8)
        data = agent.world_model.preprocess(agent.to_tensors(batch))
        post, _ = agent.world_model.train_step(data)
        assert p2e.targets(agent.world_model, post, data).shape == (4, 16, size), target
        metrics = p2e.update(agent.world_model, post, data)
        assert torch.isfinite(metrics["expl_ensemble_loss"]), target
    with pytest.raises(tools.ConfigError, match="disag_target"):
        dreamer.Dreamer(obs_space, push_right_spaces()[1], p2e_config(*extra, "--disag_target", "obs"), CPU)


def test_training_pairs_by_hand():
    # One sequence of 6 steps; an episode starts at step 3. feat[t] = t, target[t] = 100 + t and
    # action[t] = 1000 + t (the action that led to step t).
    steps = torch.arange(6.0).reshape(1, 6, 1)
    is_first = torch.tensor([[1.0, 0, 0, 1, 0, 0]])
    inputs, targets, mask = exploration.training_pairs(steps, 100 + steps, None, is_first, offset=2)
    assert inputs[0, :, 0].tolist() == [0, 1, 2, 3]
    assert targets[0, :, 0].tolist() == [102, 103, 104, 105]
    assert mask[0].tolist() == [1, 0, 0, 1]  # (1, 3) and (2, 4) straddle the episode start at 3
    inputs, targets, mask = exploration.training_pairs(steps, 100 + steps, 1000 + steps, is_first, offset=1)
    assert inputs[0].tolist() == [[0, 1001], [1, 1002], [2, 1003], [3, 1004], [4, 1005]]  # a_t leads out of t
    assert targets[0, :, 0].tolist() == [101, 102, 103, 104, 105]
    assert mask[0].tolist() == [1, 1, 0, 1, 1]
    inputs, targets, mask = exploration.training_pairs(steps, 100 + steps, None, is_first, offset=0)
    assert targets[0, :, 0].tolist() == [100, 101, 102, 103, 104, 105] and mask.all()
    with pytest.raises(tools.ConfigError, match="disag_offset"):
        exploration.training_pairs(steps, steps, None, is_first, offset=6)


@pytest.mark.parametrize("action_cond", [False, True])
def test_ensemble_loss_uses_the_offset_pairs(action_cond):
    config = p2e_config("--disag_offset", "3", "--disag_action_cond", str(action_cond))
    agent = make_agent(config)
    p2e = agent.explorer
    feat = torch.randn(2, 10, agent.world_model.rssm.feat_dim)
    target = torch.randn(2, 10, p2e.target_dim)
    action = torch.randn(2, 10, 1)
    is_first = torch.zeros(2, 10)
    is_first[1, 5] = 1.0
    loss = p2e.ensemble_loss(feat, target, action if action_cond else None, is_first)
    total, count = 0.0, 0
    with torch.no_grad():
        for b in range(2):
            for t in range(7):
                if b == 1 and t in (2, 3, 4):  # (t, t + 3] holds the episode start at 5
                    continue
                x = torch.cat([feat[b, t], action[b, t + 1]]) if action_cond else feat[b, t]
                preds = p2e.ensemble(x)  # [M, D]
                total += 0.5 * (preds - target[b, t + 3]).square().sum(-1).mean()
                count += 1
    assert loss.item() == pytest.approx(float(total) / count, rel=1e-5)


def test_config_errors():
    # With the planner on, Plan2Explore's actor proposes the candidates (plan_p2e, tests/test_novelty.py).
    assert make_agent(p2e_config("--use_plan", "True")).planner is not None
    with pytest.raises(tools.ConfigError, match="disag_models"):
        make_agent(p2e_config("--disag_models", "1"))
    with pytest.raises(tools.ConfigError, match="disag_offset"):
        make_agent(p2e_config("--disag_offset", "16"))
    with pytest.raises(tools.ConfigError, match="expl_behavior"):
        make_agent(p2e_config("--expl_behavior", "curious"))


# --------------------------------------------------------------------------- which actor acts


def test_explores_until_expl_until():
    config = tools.load_config(["dmc_vision", "plan2explore"], ["--expl_until", "200"])  # [frames], repeat 2
    schedule = dreamer.Schedule.from_config(config)
    assert [schedule.explores(s) for s in (0, 99, 100, 101, 10**6)] == [True, True, False, False, False]
    always = dreamer.Schedule.from_config(tools.load_config(["dmc_vision", "plan2explore"]))
    assert always.explores(0) and always.explores(10**9)


def test_explore_mode_uses_the_exploration_actor_and_greedy_the_task_actor():
    agent = make_agent(p2e_config())
    calls = {"expl": 0, "task": 0}
    agent.explorer.behavior.actor.register_forward_hook(lambda *_: calls.__setitem__("expl", calls["expl"] + 1))
    agent.behavior.actor.register_forward_hook(lambda *_: calls.__setitem__("task", calls["task"] + 1))
    post, _, _ = agent.observe({"position": np.zeros(1, np.float32)}, None, is_first=True)
    agent.act(post, "explore")
    assert calls == {"expl": 1, "task": 0}
    agent.act(post, "sample")
    agent.act(post, "greedy")
    assert calls == {"expl": 1, "task": 2}


def test_tiny_run_explores_then_acts_with_the_task_actor(tmp_path, monkeypatch):
    modes, expl_calls = [], []
    act, expl_act = dreamer.Dreamer.act, exploration.Plan2Explore.act
    monkeypatch.setattr(dreamer.Dreamer, "act", lambda self, post, mode: (modes.append(mode), act(self, post, mode))[1])
    monkeypatch.setattr(
        exploration.Plan2Explore, "act", lambda self, feat: (expl_calls.append(1), expl_act(self, feat))[1]
    )
    config = tools.load_config(
        ["tiny", "plan2explore"],
        [
            *PUSH_RIGHT,
            "--logdir",
            str(tmp_path),
            "--steps",
            "140",
            "--prefill",
            "100",
            "--expl_until",
            "120",
            "--log_every",
            "40",
        ],
    )
    dreamer.train(config)
    assert modes == ["explore"] * 20 + ["sample"] * 20
    assert len(expl_calls) == 20
    metrics = read_metrics(tmp_path)
    assert any("expl_intr_reward_mean" in m and "expl_actor_loss" in m for m in metrics)


# --------------------------------------------------------------------------- checkpoint


def test_checkpoint_round_trip(tmp_path):
    config = p2e_config("--disag_action_cond", "True")
    batch = push_right_batch(first_at=(0, 9))
    agent = make_agent(config, seed=0)
    for _ in range(3):
        agent.update(batch)
    dreamer.write_checkpoint(tmp_path / "ckpt.pt", agent, {"step": 7}, np.random.default_rng(1))
    restored = make_agent(config, seed=123)
    before = {k: v.clone() for k, v in restored.explorer.state_dict().items() if torch.is_tensor(v)}
    dreamer.load_checkpoint(tmp_path / "ckpt.pt", restored, {}, np.random.default_rng(5))
    saved, loaded = agent.explorer.state_dict(), restored.explorer.state_dict()
    assert saved.keys() == loaded.keys() and any(k.startswith("ensemble.") for k in saved)
    assert not all(torch.equal(before[k], saved[k]) for k in before)
    for key, value in saved.items():
        assert torch.equal(value, loaded[key]) if torch.is_tensor(value) else value == loaded[key], key
    assert restored.explorer.behavior.updates == agent.explorer.behavior.updates == 3
    for name in ("expl_ensemble", "expl_actor", "expl_critic"):
        a, b = agent.optimizer_state()[name]["state"], restored.optimizer_state()[name]["state"]
        assert a.keys() == b.keys() and a, name
        for index in a:
            for key in a[index]:
                assert torch.equal(a[index][key], b[index][key]), (name, index, key)
    torch.manual_seed(9)
    expected = agent.update(batch)
    torch.manual_seed(9)
    actual = restored.update(batch)
    for key in (
        "expl_ensemble_loss",
        "expl_actor_loss",
        "expl_critic_loss",
        "expl_intr_reward_mean",
        "expl_return_p95",
        "model_loss",
        "actor_loss",
    ):
        assert torch.equal(expected[key], actual[key]), key


def test_greedy_checkpoint_does_not_load_into_plan2explore(tmp_path):
    greedy = make_agent(p2e_config(blocks=("tiny",)))
    dreamer.write_checkpoint(tmp_path / "ckpt.pt", greedy, {"step": 1}, np.random.default_rng(0))
    with pytest.raises(tools.ConfigError, match="cannot resume"):
        dreamer.load_checkpoint(tmp_path / "ckpt.pt", make_agent(p2e_config()), {}, np.random.default_rng(0))


# --------------------------------------------------------------------------- end to end


@pytest.mark.slow
def test_maze_plan2explore_trains_logs_and_resumes(tmp_path, capsys):
    argv = [
        "--configs",
        "maze",
        "plan2explore",
        "tiny",
        "--logdir",
        str(tmp_path),
        "--log_every",
        "200",
        "--device",
        "cpu",
    ]
    assert dreamer.main([*argv, "--steps", "600"]) == 0
    first = read_metrics(tmp_path)
    assert any("expl_intr_reward_mean" in m for m in first)
    logged = [m for m in first if "expl_intr_reward_mean" in m]
    assert all(math.isfinite(m["expl_intr_reward_mean"]) and m["expl_intr_reward_std"] >= 0 for m in logged)
    assert {"expl_ensemble_loss", "expl_actor_loss", "expl_critic_loss", "model_loss", "actor_loss"} <= set(logged[-1])
    assert not any("plan_replans" in m for m in first)  # the planner is off
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    updates_before = checkpoint["counters"]["updates"]
    assert checkpoint["counters"]["step"] == 600 and updates_before > 0
    capsys.readouterr()
    assert dreamer.main([*argv, "--steps", "800"]) == 0
    assert "Resuming" in capsys.readouterr().err
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    counters = checkpoint["counters"]
    assert counters["step"] == 800 and counters["updates"] > updates_before
    # The ensemble's optimiser took one step per update, before and after the resume: it was restored.
    ensemble_steps = {float(s["step"]) for s in checkpoint["optimizers"]["expl_ensemble"]["state"].values()}
    assert ensemble_steps == {float(counters["updates"])}
    assert checkpoint["agent"]["explorer.behavior._extra_state"]["updates"] == counters["updates"]
    metrics = read_metrics(tmp_path)
    assert metrics[: len(first)] == first
    assert any("expl_intr_reward_mean" in m and m["step"] > 600 for m in metrics)
