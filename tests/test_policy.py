"""The policy's token layout, the CCTV branch, the Table VI switches and LoRA (including the eval-mode trap)."""

import copy

import pytest
import torch

from infravla.policy.configuration_infravla import InfraVLAConfig
from infravla.policy.modeling_infravla import InfraVLAPolicy, lora_targets, waypoint_loss, wrap_lora
from infravla.policy.vision import VisionConfig

SMALL = dict(d_model=32, n_layers=2, n_heads=2, vision=VisionConfig(width=16))


def batch(b=2, n=4):
    g = torch.Generator().manual_seed(0)
    return (
        torch.randint(0, 255, (b, 64, 64, 3), dtype=torch.uint8, generator=g),
        torch.randn(b, 5, generator=g),
        torch.randn(b, 384, generator=g),
        torch.randint(0, 255, (b, n, 128, 128, 3), dtype=torch.uint8, generator=g),
    )


def test_token_layout_matches_the_paper():
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL))
    ob, goal, lang, cctv = batch()
    tokens, sl = m.embed_tokens(ob, goal, lang, cctv)
    assert list(sl) == ["onboard", "goal", "language", "cctv", "action"]  # CCTV after on-board and goal
    assert sl["cctv"].stop - sl["cctv"].start == 4 * 64  # 256 cells per view pooled 2x2 to 64
    assert sl["action"].stop - sl["action"].start == 32  # 4H zero action tokens
    assert tokens.shape[1] == m.n_tokens()
    assert m(ob, goal, lang, cctv).shape == (2, 8, 4)


def test_baseline_has_no_cctv_branch():
    m = InfraVLAPolicy(InfraVLAConfig(use_cctv=False, **SMALL))
    ob, goal, lang, _ = batch()
    assert not hasattr(m, "cctv") and m(ob, goal, lang).shape == (2, 8, 4)


def test_cctv_encoder_initialised_from_onboard():
    m = InfraVLAPolicy(InfraVLAConfig(use_cctv=False, **SMALL))
    m.add_cctv()
    for (k, a), (_, b) in zip(m.onboard.state_dict().items(), m.cctv.state_dict().items()):
        assert torch.equal(a, b), k
    assert m.cctv is not m.onboard


@pytest.mark.parametrize(
    "switch,check",
    [
        (dict(cctv_tokens_per_view=16), lambda m, sl: sl["cctv"].stop - sl["cctv"].start == 4 * 16),
        (dict(shared_cctv_encoder=True), lambda m, sl: m.cctv is None),
        (dict(cctv_first=True), lambda m, sl: sl["cctv"].start == 0),
    ],
)
def test_table_six_switches(switch, check):
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL, **switch))
    _, sl = m.embed_tokens(*batch())
    assert check(m, sl)


def test_freeze_switches_remove_lora_targets():
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL))
    full = lora_targets(m)
    assert any(t.startswith("onboard.") for t in full) and any(t.startswith("blocks.") for t in full)
    frozen = lora_targets(InfraVLAPolicy(InfraVLAConfig(freeze_onboard_encoder=True, **SMALL)))
    assert not any(t.startswith("onboard.") for t in frozen) and any(t.startswith("cctv.") for t in frozen)
    both = lora_targets(InfraVLAPolicy(InfraVLAConfig(freeze_encoder_and_backbone=True, **SMALL)))
    assert not any(t.startswith(("onboard.", "blocks.")) for t in both)
    assert "head" not in full


def test_lora_acts_in_eval_mode():
    """The trap of shared/notes: fused attention fast paths skip adapters in eval mode. Ours must not."""
    torch.manual_seed(0)
    pm = wrap_lora(InfraVLAPolicy(InfraVLAConfig(**SMALL)))
    for n, p in pm.named_parameters():
        if "lora_B" in n:
            torch.nn.init.normal_(p, std=0.05)  # a trained adapter
    pm.eval()
    x = batch()
    with torch.no_grad():
        on = pm(*x)
        with pm.disable_adapter():
            off = pm(*x)
    assert (on - off).abs().max() > 1e-3
    trainable = {
        n.split(".")[2] if n.startswith("base_model.model.") else n for n, p in pm.named_parameters() if p.requires_grad
    }
    assert trainable  # adapters, the head and the new CCTV embeddings
    assert all(
        ("lora_" in n) or ("head" in n) or ("cctv_pos" in n) or ("view_emb" in n)
        for n, p in pm.named_parameters()
        if p.requires_grad
    )


def test_waypoint_loss():
    t = torch.randn(3, 8, 4)
    assert waypoint_loss(t, t, smooth_weight=0.0) == 0
    flat = torch.zeros(3, 8, 4)
    ramp = torch.arange(8.0)[None, :, None].expand(3, 8, 4)
    assert waypoint_loss(ramp, ramp) == pytest.approx(0.1 * 4.0)  # smoothness: each step moves 1 in 4 dims
    assert waypoint_loss(flat, ramp, 0.0) > 0


def test_config_round_trip():
    c = InfraVLAConfig(**SMALL, cctv_first=True)
    assert InfraVLAConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown"):
        InfraVLAConfig.from_dict({"colour": 1})
    with pytest.raises(ValueError, match="square pools"):
        InfraVLAConfig(cctv_tokens_per_view=32).cctv_pool


def test_cctv_first_only_permutes_a_bidirectional_backbone():
    """docs/results.md (Table VI) states that CCTV tokens first cannot change our policy's output: attention
    is bidirectional (``causal`` off, the default) and positions are per modality. If the default backbone
    ever changes that, this fails and that ablation row needs rerunning."""
    torch.manual_seed(0)
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL)).eval()
    first = copy.deepcopy(m)
    first.cfg.cctv_first = True
    ob, goal, lang, cctv = batch()
    with torch.no_grad():
        assert first.embed_tokens(ob, goal, lang, cctv)[1]["cctv"].start == 0
        assert torch.allclose(m(ob, goal, lang, cctv), first(ob, goal, lang, cctv), atol=1e-5)


def _cctv_states(m, ob, goal, lang, cctv):
    tokens, sl = m.embed_tokens(ob, goal, lang, cctv)
    x = m.blocks[0](tokens, None, m.attention_mask(sl, tokens.shape[1]))
    return x[:, sl["cctv"]]


def test_causal_mask_decides_what_the_cctv_tokens_see():
    """With the paper's causal mask the token order matters: CCTV tokens after the instruction are
    conditioned on it, CCTV tokens first are not (Table VI, "CCTV tokens first")."""
    torch.manual_seed(0)
    ob, goal, lang, cctv = batch()
    other = torch.randn_like(lang)
    after = InfraVLAPolicy(InfraVLAConfig(**SMALL, causal=True)).eval()
    first = copy.deepcopy(after)
    first.cfg.cctv_first = True
    with torch.no_grad():
        assert not torch.allclose(_cctv_states(after, ob, goal, lang, cctv), _cctv_states(after, ob, goal, other, cctv))
        assert torch.equal(_cctv_states(first, ob, goal, lang, cctv), _cctv_states(first, ob, goal, other, cctv))
        assert not torch.allclose(after(ob, goal, lang, cctv), first(ob, goal, lang, cctv), atol=1e-4)
        bidirectional = copy.deepcopy(after)
        bidirectional.cfg.causal = False
        assert not torch.allclose(after(ob, goal, lang, cctv), bidirectional(ob, goal, lang, cctv), atol=1e-4)


def test_causal_last_block_computes_only_the_action_tokens_exactly():
    torch.manual_seed(0)
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL, causal=True)).eval()
    ob, goal, lang, cctv = batch()
    with torch.no_grad():
        tokens, sl = m.embed_tokens(ob, goal, lang, cctv)
        mask = m.attention_mask(sl, tokens.shape[1])
        assert mask[sl["action"], sl["action"]].all() and not mask[sl["onboard"], sl["cctv"]].any()
        x = tokens
        for blk in m.blocks:
            x = blk(x, None, mask)
        full = m.head(m.ln_f(x[:, sl["action"]])).view(-1, m.cfg.horizon, 4)
        assert torch.allclose(m(ob, goal, lang, cctv), full, atol=1e-6)


def test_cctv_read_only_holds_the_cctv_tokens_at_their_input_in_every_block():
    """``cctv_read_only``: the same as the paper's sequence with the CCTV tokens reset to their input
    before every block, so they are read (keys and values) but never updated; the blocks process only
    the other 98 tokens."""
    torch.manual_seed(0)
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL, cctv_read_only=True)).eval()
    ob, goal, lang, cctv = batch()
    seen = []
    m.blocks[0].fc1.register_forward_hook(lambda mod, i, o: seen.append(i[0].shape[1]))
    with torch.no_grad():
        tokens, sl = m.embed_tokens(ob, goal, lang, cctv)
        x, c = tokens.clone(), tokens[:, sl["cctv"]]
        for blk in m.blocks:
            x = blk(x)
            x[:, sl["cctv"]] = c
        ref = m.head(m.ln_f(x[:, sl["action"]])).view(-1, m.cfg.horizon, 4)
        seen.clear()
        out = m(ob, goal, lang, cctv)
        assert torch.allclose(out, ref, atol=1e-5), (out - ref).abs().max()
        assert seen == [m.n_tokens() - 4 * 64]
        other = cctv.clone()
        other[:, 2, 40:60, 40:60] = 0  # the ceiling views still reach the actions
        assert (m(ob, goal, lang, other) - out).abs().max() > 1e-6
        paper = copy.deepcopy(m)
        paper.cfg.cctv_read_only = False
        assert not torch.allclose(paper(ob, goal, lang, cctv), out, atol=1e-4)
    m.train()
    waypoint_loss(m(ob, goal, lang, cctv), torch.zeros(2, 8, 4)).backward()
    assert m.cctv_pos.grad.abs().sum() > 0 and m.cctv.align.proj.weight.grad.abs().sum() > 0
    m.cfg.causal = True
    with pytest.raises(ValueError, match="cctv_read_only does not combine with causal"):
        m(ob, goal, lang, cctv)


@pytest.mark.parametrize("readers", ["query", "instruction"])
def test_cctv_readers_let_only_their_tokens_read_the_cameras(readers):
    """``cctv_readers``: in each block only the reader tokens attend to the read-only CCTV tokens; the
    on-board tokens (and with "instruction" the action tokens) learn of the cameras from them a block
    later, and the actions still follow the views."""
    from infravla.errors import ConfigError

    torch.manual_seed(0)
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL, cctv_read_only=True, cctv_readers=readers)).eval()
    ob, goal, lang, cctv = batch()
    first = []
    m.blocks[0].register_forward_hook(lambda mod, i, o: first.append(o))
    with torch.no_grad():
        tokens, sl = m.embed_tokens(ob, goal, lang, cctv)
        other = tokens.clone()
        other[:, sl["cctv"]] += 3 * torch.randn(other[:, sl["cctv"]].shape)  # other CCTV tokens, far apart
        out, out_other = m.backbone(tokens, sl), m.backbone(other, sl)
        assert torch.allclose(m(ob, goal, lang, cctv), out, atol=1e-6)
    moved = (first[0] - first[1]).abs().amax((0, 2)) > 1e-6  # per token of the sequence without the CCTV tokens
    n_ob = sl["onboard"].stop
    assert not moved[:n_ob].any() and moved[n_ob : n_ob + 2].all()  # goal and instruction tokens read the views
    action = moved[n_ob + 2 :]
    assert action.all() if readers == "query" else not action.any()  # the action tokens too, with "query"
    assert (out - out_other).abs().max() > 1e-4  # and through them the actions follow the cameras
    m.train()
    waypoint_loss(m(ob, goal, lang, cctv), torch.zeros(2, 8, 4)).backward()
    assert m.cctv_pos.grad.abs().sum() > 0
    with pytest.raises(ConfigError, match="cctv_readers: 'query' needs cctv_read_only"):
        InfraVLAConfig(cctv_readers="query")


CACHE_LAYOUTS = {
    "paper": {},
    "read_only": {"cctv_read_only": True},
    "read_only_query": {"cctv_read_only": True, "cctv_readers": "query"},
    "read_only_instruction": {"cctv_read_only": True, "cctv_readers": "instruction"},
    "read_only_query_patch_stem": {"cctv_read_only": True, "cctv_readers": "query", "cctv_stem": "patch"},
}


@pytest.mark.parametrize("layout", sorted(CACHE_LAYOUTS))
def test_cctv_token_cache_gives_the_full_computation(layout):
    """Closed loop reuses the tokens (and, read-only, each block's keys and values) of unchanged cells."""
    import numpy as np

    from infravla.policy.inputs import PolicyRunner
    from infravla.policy.modeling_infravla import CCTVTokenCache

    torch.manual_seed(0)
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL, **CACHE_LAYOUTS[layout])).eval()
    fast, full = PolicyRunner(m), PolicyRunner(m, incremental=False)
    rng = np.random.default_rng(0)
    obs = {
        "onboard": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8),
        "pose": np.zeros(3),
        "goal": np.zeros(3),
        "instruction": None,
        "cctv": rng.integers(0, 255, (4, 128, 128, 3), dtype=np.uint8),
    }
    for step in range(5):
        if step:
            obs = {**obs, "cctv": obs["cctv"].copy()}
            obs["cctv"][step % 4, 30 * step : 30 * step + 6, 20:27] = rng.integers(0, 255, (6, 7, 3))  # a robot moves
        a, b = fast(obs), full(obs)
        assert np.allclose(a, b, atol=1e-5), (step, np.abs(a - b).max())
        # the first step computes every CCTV token; each later one only the few cells the moved pixels reach
        share = fast._tokens.recomputed_share
        assert share == 1.0 if step == 0 else 0 < share < 0.1, (step, share)
    fast(obs)
    assert fast._tokens.recomputed_share == 0.0
    # Without the stem's hint the cache compares every cell itself.
    cache, (ob, goal, lang, cctv) = CCTVTokenCache(m), batch(1)
    with torch.no_grad():
        for step in range(3):
            cctv[0, step, 10:20, 10:20] = 255 - cctv[0, step, 10:20, 10:20]
            assert torch.allclose(m(ob, goal, lang, cctv, cache), m(ob, goal, lang, cctv), atol=1e-5)
            assert (0 < cache.recomputed_share < 0.2) if step else cache.recomputed_share == 1.0
    rel = InfraVLAPolicy(InfraVLAConfig(**SMALL, cctv_relevance=True))
    with pytest.raises(ValueError, match="cctv_relevance"):
        CCTVTokenCache(rel)
    assert PolicyRunner(rel)._tokens is None


def test_action_tokens_carry_the_instruction():
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL))
    ob, goal, lang, cctv = batch()
    tok_a, sl = m.embed_tokens(ob, goal, lang, cctv)
    tok_b, _ = m.embed_tokens(ob, goal, lang * 0 + 1, cctv)
    assert not torch.allclose(tok_a[:, sl["action"]], tok_b[:, sl["action"]])
    z = InfraVLAPolicy(InfraVLAConfig(**SMALL, instructed_action_tokens=False))
    za, _ = z.embed_tokens(ob, goal, lang, cctv)
    zb, _ = z.embed_tokens(ob, goal, lang * 0 + 1, cctv)
    assert torch.allclose(za[:, sl["action"]], zb[:, sl["action"]])  # the paper's zero tokens


def test_instruction_out_of_the_backbone_reaches_the_policy_only_as_relevance():
    """instruction_in_backbone=False: with the relevance vector zeroed the instruction has no path left
    (exactly), with it the instruction still steers; with the switch on it steers even without relevance."""
    torch.manual_seed(0)
    ob, goal, lang, cctv = batch()
    other = torch.randn(2, 384, generator=torch.Generator().manual_seed(1))
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL, cctv_relevance=True, instruction_in_backbone=False)).eval()
    with torch.no_grad():
        assert not torch.allclose(m(ob, goal, lang, cctv), m(ob, goal, other, cctv))
        m.relevance_emb.zero_()
        assert torch.equal(m(ob, goal, lang, cctv), m(ob, goal, other, cctv))
        m.cfg.instruction_in_backbone = True  # the default: the language and action tokens carry it
        assert not torch.allclose(m(ob, goal, lang, cctv), m(ob, goal, other, cctv))
    for bad in (dict(cctv_relevance=False), dict(use_cctv=False)):
        z = InfraVLAPolicy(InfraVLAConfig(**SMALL, instruction_in_backbone=False, **bad))
        with pytest.raises(ValueError, match="instruction_in_backbone=False needs"):
            z(ob, goal, lang, cctv if z.cfg.use_cctv else None)


@pytest.mark.parametrize("stem", ["conv", "patch"])
@pytest.mark.parametrize("batch_views", [False, True])
def test_incremental_stem_equals_the_full_computation(batch_views, stem):
    """Closed loop re-encodes only the cells near changed pixels; the features must be exactly the full ones
    (up to rounding), and the cells it reports changed must cover every cell that moved."""
    import numpy as np

    from infravla.policy.vision import IncrementalStem, PatchEncoder, VisionConfig, images_to_tensor

    torch.manual_seed(0)
    enc = PatchEncoder(VisionConfig(stem=stem)).eval()
    rng = np.random.default_rng(0)
    views = rng.integers(0, 255, (4, 128, 128, 3), dtype=np.uint8)
    inc = IncrementalStem(enc, batch_views)
    inc(views)
    for y, x in ((3, 5), (60, 61), (110, 118), (0, 120)):  # a robot-sized change, including at the borders
        views = views.copy()
        views[1, y : y + 9, x : x + 7] = rng.integers(0, 255, (min(9, 128 - y), min(7, 128 - x), 3))
        got = inc(views).clone()
        with torch.no_grad():
            full = enc(images_to_tensor(views))
        assert torch.allclose(got, full, atol=1e-5), (y, x, (got - full).abs().max())
        # a patch stem recomputes only the cells the change lies in: at most 2 x 2 of them here
        assert inc.recomputed_share < (0.2 if stem == "conv" else 4 / 256 + 1e-9)
    # Several views at once, with windows of different sizes (one window size serves them all), at borders.
    for (y0, x0), (y1, x1) in (((0, 0), (120, 121)), ((64, 2), (5, 100)), ((127, 127), (40, 40))):
        views = views.copy()
        views[0, y0 : y0 + 3, x0 : x0 + 2] = rng.integers(0, 255, (min(3, 128 - y0), min(2, 128 - x0), 3))
        views[2, y1 : y1 + 11, x1 : x1 + 6] = rng.integers(0, 255, (min(11, 128 - y1), min(6, 128 - x1), 3))
        before = inc.acts[-1].copy()
        got = inc(views).clone()
        with torch.no_grad():
            full = enc(images_to_tensor(views))
        assert torch.allclose(got, full, atol=1e-5), (y0, x0, y1, x1, (got - full).abs().max())
        reported = np.zeros((before.shape[0], *before.shape[2:]), bool)
        for v, r0, r1, c0, c1 in inc.changed:
            reported[v, r0:r1, c0:c1] = True
        moved = (got.numpy() != before).any(1)
        assert not (moved & ~reported).any(), (y0, x0, y1, x1)  # what pooling and the token cache recompute
    assert torch.equal(inc(views), got)  # nothing changed: nothing recomputed
    assert inc.recomputed_share == 0.0
    # The change is found 8 bytes at a time, then byte by byte: exact even across a view's boundary.
    edge = views.copy()
    edge[0, -1, -1, 2] ^= 1  # the last byte of view 0 and the first of view 1
    edge[1, 0, 0, 0] ^= 1
    edge[3, 64, 5, 1] ^= 1
    found = inc._changed_bytes(edge)
    assert [(v, i.tolist()) for v, i in found] == [(0, [128 * 128 * 3 - 1]), (1, [0]), (3, [(64 * 128 + 5) * 3 + 1])]
    assert np.array_equal(inc.prev, edge) and inc._changed_bytes(edge) == []


def test_cctv_relevance_marks_the_cells_most_like_the_instruction():
    """The relevance switch: a frozen comparison in the aligned space, standardised per sample, zero without
    an instruction, outside LoRA; its learned vector trains."""
    torch.manual_seed(0)
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL, cctv_relevance=True))
    ob, goal, lang, cctv = batch()
    feats = torch.randn(2, 4, 64, 16)  # pooled stem features (B, N, cells, width)
    target = (1, 37)  # view 1, cell 37 of sample 0 is "the named object"
    lang = m.relevance_align.proj(feats[:, target[0], target[1]]).detach()  # instructions pointing at it
    z = m.relevance(feats, lang)
    assert z.shape == (2, 4 * 64)
    assert int(z[0].argmax()) == target[0] * 64 + target[1]
    assert z.mean(1).abs().max() < 1e-5 and torch.allclose(z.std(1), torch.ones(2), atol=1e-4)
    swapped = feats[:, [1, 0, 2, 3]]  # swap two views: the relevance follows the view, not its slot
    assert int(m.relevance(swapped, lang)[0].argmax()) == target[1]
    assert torch.equal(m.relevance(feats, torch.zeros(2, 384)), torch.zeros(2, 256))
    # It reaches the tokens: with and without the switch differ only where it acts.
    tok, sl = m.embed_tokens(ob, goal, lang, feats)
    assert tok.shape[1] == m.n_tokens() and m(ob, goal, lang, feats).shape == (2, 8, 4)
    pm = wrap_lora(m)
    names = {n for n, p in pm.named_parameters() if p.requires_grad}
    assert any("relevance_emb" in n for n in names)
    assert not any("relevance_align" in n for n in names)
    assert not any(t.startswith("relevance_align") for t in lora_targets(m))


def test_cctv_relevance_head_is_the_shipped_alignment_and_round_trips(tmp_path):
    from infravla.policy.checkpoint import load_policy, save_policy
    from infravla.policy.vision import SHIPPED_VISION, load_vision_state
    from infravla.train.finetune import TrainConfig, build_policy

    torch.manual_seed(0)
    _, align_state = load_vision_state(SHIPPED_VISION)
    # Stage 1's path (the CCTV branch added to the shipped base, whose own head has adapted) and a fresh policy.
    staged = build_policy(TrainConfig(init="base", lora=False, policy={"cctv_relevance": True}))
    model = build_policy(TrainConfig(lora=False, policy={"cctv_relevance": True}))
    for m in (staged, model):
        for k, v in align_state.items():
            assert torch.equal(m.relevance_align.state_dict()[k], v), k
    assert not torch.equal(staged.onboard.align.proj.weight, staged.relevance_align.proj.weight)
    with torch.no_grad():
        model.relevance_emb.add_(1.0)
    save_policy(model, tmp_path / "p")
    loaded, _ = load_policy(tmp_path / "p")
    x = batch()
    with torch.no_grad():
        assert torch.allclose(loaded(*x), model.eval()(*x), atol=1e-6)


VOCAB = ("move toward the barrel", "move toward the box", "move toward the forklift", "move toward the traffic cone")


def test_instruction_vocabulary_grounds_a_phrasing_to_the_instruction_it_names():
    """With a vocabulary, at inference "could you go to the box?" gives the policy exactly the tokens of
    "move toward the box"; a missing instruction stays missing; in training mode nothing is replaced."""
    from infravla.policy import language

    m = InfraVLAPolicy(InfraVLAConfig(**SMALL, instruction_vocabulary=VOCAB)).eval()
    ob, goal, _, cctv = batch(b=3)
    texts = ["could you go to the box?", "move toward the box", "HEAD FOR THE FORKLIFT"]
    lang = torch.from_numpy(language.embed(texts))
    lang[2] = 0  # the third sample has no instruction
    grounded = m.ground(lang)
    assert torch.equal(grounded[0], torch.from_numpy(language.embed("move toward the box")))
    assert torch.equal(grounded[1], lang[1]) and torch.equal(grounded[2], torch.zeros(384))
    with torch.no_grad():
        a, b = m(ob, goal, lang, cctv), m(ob, goal, grounded, cctv)
    assert torch.equal(a, b)
    assert not torch.equal(m.train().ground(lang), grounded)  # training keeps the phrasing's embedding
    plain = InfraVLAPolicy(InfraVLAConfig(**SMALL)).eval()
    assert torch.equal(plain.ground(lang), lang)  # no vocabulary: the paper's layout, untouched
    assert language.nearest("could you go to the box?", VOCAB)[0] == "move toward the box"


@pytest.mark.parametrize("bad", [("",), ("go", "go"), ("go", 3)])
def test_instruction_vocabulary_rejects_blank_repeated_or_non_text(bad):
    from infravla.errors import ConfigError

    with pytest.raises(ConfigError, match="instruction_vocabulary"):
        InfraVLAConfig(**SMALL, instruction_vocabulary=bad)


def _sharpen_view_terms(m):
    """Make the view terms large, as training makes them, so that a policy that mixes views up shows it."""
    with torch.no_grad():
        if m.cfg.camera_embedding == "pose":
            m.camera_mlp[2].weight.mul_(100.0)
        else:
            m.view_emb.normal_(0, 2.0)


def test_pose_tokens_know_their_camera_not_their_position():
    """With camera_embedding "pose" each CCTV token carries its camera: views shown in another order with
    their cameras give the same tokens, reordered, and so the same action (the backbone knows no other
    order among the views). The paper's index embedding ties a view to its position instead."""
    from infravla import floorplan as fp

    ob, goal, lang, cctv = batch(1)
    perm = [2, 0, 3, 1]
    cams = fp.PAPER.cameras
    for emb in ("index", "pose"):
        torch.manual_seed(0)
        m = InfraVLAPolicy(InfraVLAConfig(**SMALL, camera_embedding=emb)).eval()
        with torch.no_grad():
            tok, sl = m.embed_tokens(ob, goal, lang, cctv)
            a = m(ob, goal, lang, cctv)
            m.set_cameras([cams[i] for i in perm])
            tok_p, _ = m.embed_tokens(ob, goal, lang, cctv[:, perm])
            b = m(ob, goal, lang, cctv[:, perm])
        per_view = tok[0, sl["cctv"]].view(4, -1, tok.shape[-1])
        same = torch.allclose(tok_p[0, sl["cctv"]].view(4, -1, tok.shape[-1]), per_view[perm], atol=1e-6)
        assert same == (emb == "pose"), emb
        if emb == "pose":
            assert torch.allclose(a, b, atol=1e-5)


def test_a_pose_policy_takes_any_number_of_views(tmp_path):
    import numpy as np

    from infravla import floorplan as fp
    from infravla.bench import paper_hall_with_cameras
    from infravla.policy.agent import InfraVLAAgent
    from infravla.policy.checkpoint import load_policy, save_policy
    from infravla.policy.inputs import PolicyRunner
    from infravla.policy.protocol import CameraView, Observation

    torch.manual_seed(0)
    m = InfraVLAPolicy(InfraVLAConfig(**SMALL, camera_embedding="pose")).eval()
    _sharpen_view_terms(m)
    eight = fp.load_facility(paper_hall_with_cameras(8, tmp_path)).cameras
    ob, goal, lang, cctv = batch(1, n=8)
    with pytest.raises(ValueError, match="8 ceiling views but 4 cameras"):
        m(ob, goal, lang, cctv)
    m.set_cameras(eight)
    with torch.no_grad():
        out8 = m(ob, goal, lang, cctv)
    assert out8.shape == (1, 8, 4)
    index = InfraVLAPolicy(InfraVLAConfig(**SMALL)).eval()
    with pytest.raises(ValueError, match="reads 4 ceiling views by their position; got 8"):
        index(ob, goal, lang, cctv)
    # the closed-loop path (tokens cached per cell) gives the full computation, also after the cameras change
    rng = np.random.default_rng(0)
    obs = {"onboard": ob[0].numpy(), "pose": np.zeros(3), "goal": np.zeros(3), "instruction": None}
    fast, full = PolicyRunner(m), PolicyRunner(m, incremental=False)
    for n, cams in ((8, eight), (4, fp.PAPER.cameras), (4, fp.PAPER.cameras[::-1])):
        m.set_cameras(cams)
        o = {**obs, "cctv": rng.integers(0, 255, (n, 128, 128, 3), dtype=np.uint8)}
        assert np.allclose(fast(o), full(o), atol=1e-5)
    # the agent takes its cameras from the observation, and the configuration survives a save
    save_policy(m, tmp_path / "pose")
    loaded, _ = load_policy(tmp_path / "pose")
    assert loaded.cfg.camera_embedding == "pose"
    agent = InfraVLAAgent(loaded)
    assert agent.spec.cameras is None
    views = tuple(CameraView(c.name, c.eye, c.target, c.fov_deg, cctv[0, i].numpy()) for i, c in enumerate(eight))
    wp = agent.act(Observation(ob[0].numpy(), views, (0.0, 0.0, 0.0), None, None, 0))
    loaded.set_cameras(eight)
    want = PolicyRunner(loaded, incremental=False)({**obs, "cctv": cctv[0].numpy()})
    assert np.allclose(wp, want, atol=1e-5)


def test_the_robots_own_pose_reaches_only_a_policy_that_reads_it():
    """goal_features carries the robot's pose after the paper's five goal features; a paper policy reads
    only those five, a policy with robot_pose all nine, and adding the pose input changes nothing until
    it is trained (its last layer starts at zero)."""
    import numpy as np

    from infravla.policy.inputs import GOAL_FEATURES, POSE_UNIT_M, goal_features

    g = goal_features((2.0, -1.0, 0.5), (6.0, 3.0, 0.0))
    assert g.shape == (GOAL_FEATURES,) and g[4] == 1.0
    assert np.allclose(g[5:], [2.0 / POSE_UNIT_M, -1.0 / POSE_UNIT_M, np.cos(0.5), np.sin(0.5)])
    assert np.all(goal_features((2.0, -1.0, 0.5), None)[:5] == 0)
    ob, _, lang, cctv = batch(2)
    here = torch.tensor(np.stack([goal_features((2.0, -1.0, 0.5), None)] * 2))
    there = torch.tensor(np.stack([goal_features((-9.0, 4.0, 3.0), None)] * 2))
    torch.manual_seed(0)
    paper = InfraVLAPolicy(InfraVLAConfig(**SMALL)).eval()
    posed = copy.deepcopy(paper)
    posed.add_robot_pose()
    with torch.no_grad():
        a = paper(ob, here, lang, cctv)
        assert torch.equal(a, paper(ob, there, lang, cctv))  # the paper's policy knows no pose of its own
        assert torch.equal(a, paper(ob, here[:, :5], lang, cctv))
        assert torch.equal(a, posed(ob, here, lang, cctv))  # added at zero: the same policy until trained
        posed.pose_mlp[2].weight.normal_(0, 0.5)
        assert not torch.allclose(posed(ob, here, lang, cctv), posed(ob, there, lang, cctv))
    assert posed.cfg.robot_pose and InfraVLAPolicy(InfraVLAConfig(**SMALL, robot_pose=True)).pose_mlp is not None
    with pytest.raises(ValueError, match="robot's pose"):
        posed(ob, here[:, :5], lang, cctv)
    trainable = {n for n, p in wrap_lora(posed).named_parameters() if p.requires_grad}
    assert any("pose_mlp" in n and "base_layer" in n for n in trainable)  # trained in full under LoRA
