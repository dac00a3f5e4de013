"""The language encoder and the miniature SigLIP alignment of the vision encoder."""

import json

import numpy as np
import torch

from infravla.policy import language
from infravla.policy.vision import PatchEncoder, VisionConfig, images_to_tensor
from infravla.train import align


def test_language_encoder_is_offline_and_knows_synonyms():
    names = ["forklift", "barrel", "box", "traffic cone"]
    e = language.embed([f"move toward the {n}" for n in names])
    assert e.shape == (4, 384)
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 1, atol=1e-5)
    lift = language.embed("move toward the lift truck")
    assert names[int(np.argmax(e @ lift))] == "forklift"
    assert language.embed("move toward the box") is not None and len(language._cache) >= 5  # cached


def test_encoder_shapes_match_the_token_layout():
    enc = PatchEncoder(VisionConfig(width=16))
    x = images_to_tensor(np.zeros((2, 128, 128, 3), np.uint8))
    assert enc(x).shape == (2, 16, 16, 16)  # 256 cells per ceiling view
    assert enc(images_to_tensor(np.zeros((1, 64, 64, 3), np.uint8))).shape == (1, 16, 8, 8)


def test_cell_and_pooled_labels():
    seg = np.zeros((16, 16), np.int64)
    seg[0:8, 0:8] = 7  # object uid 7 fills the top-left cell
    seg[8:10, 8:10] = 9  # 4 px of uid 9: just enough for a cell
    seg[0:1, 8:11] = 9  # 3 px: not enough
    lab = align._cell_labels(seg, {7: 1, 9: 2}, 8)
    assert lab.tolist() == [[1, -1], [-1, 2]]
    pooled = align._pool_labels(lab[None], 2)
    assert pooled.tolist() == [[1]]  # a tie (one cell each) goes to the lower kind index
    lab[0, 1] = 2  # now two cells of kind 2 against one of kind 1
    assert align._pool_labels(lab[None], 2).tolist() == [[2]]
    assert align._pool_labels(np.full((1, 2, 2), -1), 2).tolist() == [[-1]]  # no object: unlabelled


def test_alignment_run_end_to_end(tmp_path):
    torch.manual_seed(0)
    cfg = align.AlignConfig(scenes=6, probe_scenes=2, steps=40, batch=8, vision=VisionConfig(width=32))
    r = align.run(cfg, tmp_path, progress=False)
    assert (tmp_path / "vision.safetensors").exists() and (tmp_path / "align_curve.png").exists()
    saved = json.loads((tmp_path / "vision.json").read_text())
    assert saved["probe"]["canonical"]["cells"]["n"] > 0
    assert r["final_loss"] < r["initial_loss"]
    from safetensors.torch import load_file

    state = load_file(str(tmp_path / "vision.safetensors"))
    enc = PatchEncoder(cfg.vision)
    enc.load_state_dict({k[len("encoder.") :]: v for k, v in state.items() if k.startswith("encoder.")})


def test_similarity_init_makes_attention_follow_token_similarity():
    from infravla.policy.modeling_infravla import Attention, similarity_init

    torch.manual_seed(0)
    attn = Attention(64, 4)
    similarity_init(attn, 2.0)
    keys = torch.randn(50, 64)
    queries = keys + 0.5 * torch.randn(50, 64)  # each query is a noisy copy of one key (an object's name)
    with torch.no_grad():
        found = (attn.q(queries) @ attn.k(keys).T).argmax(1)
        assert (found == torch.arange(50)).float().mean() > 0.9  # it attends to the key it resembles
        fresh = Attention(64, 4)  # a default initialisation does not
        assert (((fresh.q(queries) @ fresh.k(keys).T).argmax(1) == torch.arange(50)).float().mean()) < 0.3


def test_binding_probe_runs_end_to_end(tmp_path):
    from infravla.train.binding import VARIANTS, BindingConfig, run

    r = run(BindingConfig(train_scenes=4, test_scenes=2, steps=3, batch=4, d_model=32), tmp_path, progress=False)
    saved = json.loads((tmp_path / "binding_probe.json").read_text())
    for name in VARIANTS:
        assert 0.0 <= saved[name]["test_accuracy"] <= 1.0 and saved[name]["curve"]
        assert 0.0 <= saved[name]["similarity_readout_accuracy"] <= 1.0
    assert r["config"]["steps"] == 3 and len(saved["aligned_encoder"]["curve"]) >= 1
    # The parameter-free readout (no training involved) finds the named object's view with the aligned
    # encoder in every test scene, and not with an untrained one: a broken encoder, alignment head or
    # readout fails here even at this size.
    assert saved["aligned_encoder"]["similarity_readout_accuracy"] == 1.0
    assert saved["untrained_encoder"]["similarity_readout_accuracy"] <= 0.5


def test_similarity_readout_finds_the_view_holding_the_named_embedding():
    """The parameter-free readout (the ceiling of the policy's cctv_relevance channel): a view holding a
    token equal to an instruction's embedding wins, for any wording passed in."""
    from infravla.train import binding

    rng = np.random.default_rng(0)
    words = ["lift truck", "canister", "package", "safety cone"]
    bank = torch.from_numpy(language.embed([f"move toward the {w}" for w in words]))
    n, t = 6, 8
    aisles = np.stack([rng.permutation(4) for _ in range(n)])  # (scene, kind) -> aisle
    cells = 0.01 * torch.randn(n, 4, t, 384, generator=torch.Generator().manual_seed(0))
    view_of_aisle = {int(a): v for v, a in enumerate(binding.VIEW_AISLE)}
    for i in range(n):
        for k in range(4):
            cells[i, view_of_aisle[int(aisles[i, k])], rng.integers(t)] = bank[k]
    assert binding.similarity_readout_per_word(cells, aisles, words) == [1.0] * 4
    assert binding.similarity_readout(cells, aisles, words, top=1) == 1.0
    wrong = (aisles + 1) % 4  # every object claimed one aisle over: never right
    assert binding.similarity_readout(cells, wrong, words) == 0.0
