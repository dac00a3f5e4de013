"""Paper-size reproductions (``python -m pytest -m slow``): minutes, not seconds."""

import pytest

from infravla.data.datagen import PAPER_SCENES, DatagenConfig, generate
from infravla.data.store import Dataset


@pytest.mark.slow
def test_paper_size_semantic_dataset(tmp_path):
    generate(DatagenConfig("semantic", PAPER_SCENES["semantic"], seed=0), tmp_path, workers=2, progress=False)
    st = Dataset(tmp_path).stats()
    assert (st["train_trajectories"], st["val_trajectories"]) == (552, 48)
    assert st["supervisor_success"] == 1.0
    assert 0.04 <= st["cf_snippet_share"] <= 0.08  # paper: 5.7 %
