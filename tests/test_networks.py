"""RSSM shapes and resets, heads, and the world model's loss on a tiny config."""

import pytest
import torch

import networks
import tools


def tiny_rssm(discrete=4, embed=7, action=3):
    torch.manual_seed(0)
    return networks.RSSM(
        stoch=5, deter=8, hidden=6, discrete=discrete, action_dim=action, embed_dim=embed, rec_depth=2, unimix=0.01
    )


@pytest.mark.parametrize("discrete", [4, 0])
def test_rssm_shapes(discrete):
    rssm = tiny_rssm(discrete)
    batch, length = 3, 6
    post, prior = rssm.observe(torch.randn(batch, length, 7), torch.randn(batch, length, 3), torch.zeros(batch, length))
    stoch_shape = (batch, length, 5, 4) if discrete else (batch, length, 5)
    assert post["stoch"].shape == stoch_shape and post["deter"].shape == (batch, length, 8)
    assert rssm.get_feat(post).shape == (batch, length, rssm.feat_dim)
    assert rssm.feat_dim == (5 * 4 if discrete else 5) + 8
    assert rssm.get_dist(prior).entropy().shape == (batch, length)
    rep, dyn = rssm.kl_terms(post, prior)
    assert rep.shape == dyn.shape == (batch, length) and torch.allclose(rep, dyn)
    state = {k: v[:, -1] for k, v in post.items()}
    step_prior = rssm.img_step(state, torch.randn(batch, 3))
    assert step_prior["deter"].shape == (batch, 8)


def test_observe_matches_obs_step_and_uses_the_prior_of_the_same_deter():
    rssm = tiny_rssm()
    embed, action = torch.randn(2, 4, 7), torch.randn(2, 4, 3)
    is_first = torch.zeros(2, 4)
    is_first[:, 0] = 1
    torch.manual_seed(1)
    post_seq, prior_seq = rssm.observe(embed, action, is_first)
    torch.manual_seed(1)
    state = rssm.initial(2)
    for t in range(4):
        post, prior = rssm.obs_step(state, action[:, t], embed[:, t], is_first[:, t])
        assert torch.allclose(post["deter"], post_seq["deter"][:, t], atol=1e-6)
        assert torch.allclose(prior["logits"], prior_seq["logits"][:, t], atol=1e-5)
        state = post


def test_is_first_resets_state_and_action():
    rssm = tiny_rssm()
    initial = rssm.initial(2)
    state = {k: torch.randn_like(v) for k, v in initial.items()}
    action, embed = torch.randn(2, 3), torch.randn(2, 7)
    post_reset, _ = rssm.obs_step(state, action, embed, torch.tensor([1.0, 0.0]))
    post_fresh, _ = rssm.obs_step(initial, torch.zeros(2, 3), embed, torch.tensor([0.0, 0.0]))
    post_kept, _ = rssm.obs_step(state, action, embed, torch.tensor([0.0, 0.0]))
    assert torch.allclose(post_reset["deter"][0], post_fresh["deter"][0], atol=1e-6)  # reset row
    assert torch.allclose(post_reset["deter"][1], post_kept["deter"][1], atol=1e-6)  # untouched row
    assert not torch.allclose(post_reset["deter"][0], post_kept["deter"][0])


def test_prior_entropy_is_sum_of_unimixed_categoricals():
    rssm = tiny_rssm()
    prior = rssm.img_step(rssm.initial(2), torch.zeros(2, 3))
    probs = 0.99 * torch.softmax(prior["logits"], -1) + 0.01 / 4
    expected = -(probs * probs.log()).sum((-1, -2))
    assert torch.allclose(rssm.get_dist(prior).entropy(), expected, atol=1e-6)


def test_learned_initial_state_gets_gradient():
    rssm = tiny_rssm()
    post, _ = rssm.observe(torch.randn(2, 3, 7), torch.randn(2, 3, 3), torch.ones(2, 3))
    post["deter"].sum().backward()
    assert rssm.init_deter.grad is not None and rssm.init_deter.grad.abs().sum() > 0


def test_encoder_decoder_shapes_and_key_regex():
    cfg = tools.load_config(["tiny"])
    shapes = {"image": (64, 64, 3), "position": (3,), "velocity": (2,)}
    enc_cfg = tools.Config({**cfg.encoder.to_dict(), "mlp_keys": "pos.*", "cnn_keys": "image"})
    encoder = networks.MultiEncoder(shapes, enc_cfg)
    assert set(encoder.mlp_shapes) == {"position"} and set(encoder.cnn_shapes) == {"image"}
    obs = {"image": torch.rand(2, 5, 64, 64, 3), "position": torch.randn(2, 5, 3), "velocity": torch.randn(2, 5, 2)}
    assert encoder(obs).shape == (2, 5, encoder.out_dim)
    dec_cfg = tools.Config({**cfg.decoder.to_dict(), "mlp_keys": "pos.*", "cnn_keys": "image"})
    decoder = networks.MultiDecoder(10, shapes, dec_cfg)
    dists = decoder(torch.randn(2, 5, 10))
    assert dists["image"].mode().shape == (2, 5, 64, 64, 3)
    assert dists["position"].mode().shape == (2, 5, 3)
    assert dists["image"].log_prob(obs["image"]).shape == (2, 5)
    with pytest.raises(ValueError, match="selects no observation"):
        networks.MultiEncoder(shapes, tools.Config({**enc_cfg.to_dict(), "mlp_keys": "$^", "cnn_keys": "$^"}))


def test_a_binary_vector_decoder_scores_one_hot_cells_by_bernoulli_likelihood():
    cfg = tools.load_config(["tiny"])
    shapes = {"vector": (6,)}
    dec_cfg = tools.Config({**cfg.decoder.to_dict(), "mlp_keys": "vector", "cnn_keys": "$^", "vector_dist": "binary"})
    decoder = networks.MultiDecoder(10, shapes, dec_cfg)
    dist = decoder(torch.randn(2, 5, 10))["vector"]
    cell = torch.nn.functional.one_hot(torch.tensor(2), 6).float().expand(2, 5, 6)
    expected = -torch.nn.functional.binary_cross_entropy_with_logits(dist.logits, cell, reduction="none").sum(-1)
    assert dist.log_prob(cell).shape == (2, 5) and torch.allclose(dist.log_prob(cell), expected)
    assert set(dist.mode().unique().tolist()) <= {0.0, 1.0}
    bad = tools.Config({**dec_cfg.to_dict(), "vector_dist": "onehot"})
    with pytest.raises(ValueError, match="vector_dist one of symlog_mse, binary"):
        networks.MultiDecoder(10, shapes, bad)


def test_preprocess_scales_the_images_it_reads_and_leaves_out_the_others():
    import models

    cfg = tools.load_config(
        ["tiny"],
        [
            "--encoder.mlp_keys",
            "position",
            "--encoder.cnn_keys",
            "$^",
            "--decoder.mlp_keys",
            "position",
            "--decoder.cnn_keys",
            "$^",
        ],
    )
    shapes = {"image": (8, 8, 3), "map": (8, 8, 3), "position": (3,)}
    pixels = torch.randint(0, 256, (2, 4, 8, 8, 3), dtype=torch.uint8)
    batch = {
        "image": pixels,
        "map": pixels,
        "position": torch.randn(2, 4, 3).double(),
        "is_terminal": torch.tensor([[0, 0, 0, 1]] * 2, dtype=torch.uint8).float(),
    }
    data = models.WorldModel(shapes, 2, cfg).preprocess(batch)
    assert set(data) == {"position", "is_terminal", "cont"}  # no network reads image or map
    assert data["position"].dtype == torch.float32 and data["cont"].tolist() == [[1, 1, 1, 0]] * 2
    cfg = tools.load_config(["tiny"], ["--encoder.cnn_keys", "image", "--decoder.cnn_keys", "image"])
    data = models.WorldModel(shapes, 2, cfg).preprocess(batch)
    assert set(data) == {"image", "position", "is_terminal", "cont"}
    assert torch.equal(data["image"], pixels.float() / 255.0)


def test_critic_starts_at_zero_with_outscale_zero():
    head = networks.TwoHotHead(6, 2, 8, "SiLU", True, outscale=0.0)
    assert torch.allclose(head(torch.randn(4, 6)).mean(), torch.zeros(4, 1), atol=1e-6)


def test_entropy_head_trains_on_kl_without_touching_the_representation():
    import models

    cfg = tools.load_config(
        ["tiny"],
        [
            "--encoder.mlp_keys",
            ".*",
            "--encoder.cnn_keys",
            "$^",
            "--decoder.mlp_keys",
            ".*",
            "--decoder.cnn_keys",
            "$^",
        ],
    )
    torch.manual_seed(0)
    wm = models.WorldModel({"position": (2,)}, 1, cfg)
    data = wm.preprocess(
        {
            "position": torch.randn(2, 5, 2),
            "action": torch.randn(2, 5, 1),
            "reward": torch.randn(2, 5),
            "is_first": torch.zeros(2, 5),
            "is_terminal": torch.zeros(2, 5),
        }
    )
    _, _, metrics = wm.loss(data)
    assert "entropy_loss" in metrics
    metrics["entropy_loss"].backward()
    assert all(p.grad is None for p in wm.encoder.parameters())  # detached h_t: no representation gradient
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in wm.heads["entropy"].parameters())


# --------------------------------------------------------------------------- fidelity with dreamerv3-torch


def test_window_without_state_starts_from_the_initial_state_with_a_zero_action():
    """dreamerv3-torch marks every sampled window's first step is_first; hand-built reference."""
    rssm = tiny_rssm()
    embed, action = torch.randn(2, 3, 7), torch.ones(2, 3, 3)  # real, non-zero previous actions
    torch.manual_seed(5)
    post, _ = rssm.observe(embed, action, torch.zeros(2, 3))
    with torch.no_grad():
        init = rssm.initial(2)
        x = rssm.img_in(torch.cat([init["stoch"].flatten(1), torch.zeros(2, 3)], -1))
        deter0 = rssm.cell(x, rssm.cell(x, torch.tanh(rssm.init_deter).expand(2, -1)))  # rec_depth 2
        x_real = rssm.img_in(torch.cat([init["stoch"].flatten(1), action[:, 0]], -1))
        deter0_real_action = rssm.cell(x_real, rssm.cell(x_real, torch.tanh(rssm.init_deter).expand(2, -1)))
    assert torch.allclose(post["deter"][:, 0], deter0, atol=1e-6)
    assert not torch.allclose(post["deter"][:, 0], deter0_real_action, atol=1e-3)
    # Step 1 continues from step 0's posterior with the real action (no reset mid-window).
    with torch.no_grad():
        x1 = rssm.img_in(torch.cat([post["stoch"][:, 0].flatten(1), action[:, 1]], -1))
        deter1 = rssm.cell(x1, rssm.cell(x1, post["deter"][:, 0]))
    assert torch.allclose(post["deter"][:, 1], deter1, atol=1e-6)


def test_window_with_a_given_state_continues_from_it():
    rssm = tiny_rssm()
    embed, action = torch.randn(2, 2, 7), torch.ones(2, 2, 3)
    state = {
        k: v.detach() for k, v in rssm.observe(torch.randn(2, 1, 7), torch.zeros(2, 1, 3), torch.ones(2, 1))[0].items()
    }
    state = {k: v[:, -1] for k, v in state.items()}
    torch.manual_seed(2)
    post, _ = rssm.observe(embed, action, torch.zeros(2, 2), state)
    with torch.no_grad():
        x = rssm.img_in(torch.cat([state["stoch"].flatten(1), action[:, 0]], -1))
        deter0 = rssm.cell(x, rssm.cell(x, state["deter"]))
    assert torch.allclose(post["deter"][:, 0], deter0, atol=1e-6)


def test_rec_depth_two_applies_the_cell_twice_to_the_same_input():
    """This library's depth 2: h = GRU(x, GRU(x, h_prev)) (dreamerv3-torch: GRU(GRU(x, h_prev), h_prev))."""
    torch.manual_seed(0)
    rssm = networks.RSSM(stoch=5, deter=6, hidden=6, discrete=4, action_dim=3, embed_dim=7, rec_depth=2)
    state = {k: torch.randn_like(v) for k, v in rssm.initial(2).items()}
    action = torch.randn(2, 3)
    with torch.no_grad():
        x = rssm.img_in(torch.cat([state["stoch"].flatten(1), action], -1))
        ours = rssm.cell(x, rssm.cell(x, state["deter"]))
        reference_form = rssm.cell(rssm.cell(x, state["deter"]), state["deter"])
        got = rssm.img_step(state, action)["deter"]
    assert torch.allclose(got, ours, atol=1e-6)
    assert not torch.allclose(got, reference_form, atol=1e-3)
    rssm.rec_depth = 1
    with torch.no_grad():
        assert torch.allclose(rssm.img_step(state, action)["deter"], rssm.cell(x, state["deter"]), atol=1e-6)


def test_posterior_input_halves_have_the_std_of_one_fused_layer():
    """Both halves of Linear(cat(h, embed)) start with std sqrt(1 / fan_avg) of the fused layer."""
    torch.manual_seed(0)
    deter, embed, hidden = 256, 2048, 256
    rssm = networks.RSSM(stoch=4, deter=deter, hidden=hidden, discrete=4, action_dim=2, embed_dim=embed)
    expected = (1.0 / ((deter + embed + hidden) / 2)) ** 0.5  # 0.0280; separately the h half had 0.0625
    for layer in (rssm.obs_deter, rssm.obs_embed):
        assert layer.weight.std().item() == pytest.approx(expected, rel=0.05)
        assert layer.weight.abs().max().item() <= 2 * expected / 0.87962566103423978 + 1e-6  # truncated at 2 sigma
    assert rssm.obs_embed.bias is None or torch.equal(rssm.obs_embed.bias, torch.zeros_like(rssm.obs_embed.bias))


def test_open_loop_prediction_ignores_observations_after_the_context():
    import models

    cfg = tools.load_config(
        ["tiny"],
        [
            "--encoder.mlp_keys",
            ".*",
            "--encoder.cnn_keys",
            "$^",
            "--decoder.mlp_keys",
            ".*",
            "--decoder.cnn_keys",
            "$^",
        ],
    )
    torch.manual_seed(0)
    wm = models.WorldModel({"position": (2,)}, 1, cfg)
    batch = {
        "position": torch.randn(2, 6, 2),
        "action": torch.randn(2, 6, 1),
        "reward": torch.randn(2, 6),
        "is_first": torch.zeros(2, 6),
        "is_terminal": torch.zeros(2, 6),
    }
    changed = dict(batch, position=batch["position"].clone())
    changed["position"][:, 3:] += 10.0  # only what comes after the context
    torch.manual_seed(1)
    first = wm.open_loop(wm.preprocess(batch), context=3)
    torch.manual_seed(1)
    second = wm.open_loop(wm.preprocess(changed), context=3)
    assert first["position"].shape == (2, 6, 2) and first["prior_entropy"].shape == (2, 6)
    assert first["reward"].shape == (2, 6)
    assert torch.allclose(first["position"], second["position"])  # the prediction never saw them
    # The context steps are the posterior's reconstruction: the same as the loss's decoder input.
    changed["position"][:, :3] += 10.0
    torch.manual_seed(1)
    third = wm.open_loop(wm.preprocess(changed), context=3)
    assert not torch.allclose(first["position"][:, :3], third["position"][:, :3])
    with pytest.raises(ValueError, match="context"):
        wm.open_loop(wm.preprocess(batch), context=6)
