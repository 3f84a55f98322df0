"""ADE20K -> vocabulary grouping against the real SegFormer label list, and the DLPack bridge."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from mdjax.vocab import DEFAULT_VOCAB
from perception import ade20k

ID2LABEL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ade20k" / "ade20k_id2label.json"


@pytest.fixture(scope="module")
def id2label():
    if not ID2LABEL.exists():
        pytest.skip(f"reference data {ID2LABEL} is missing (see ../shared/data/README.md)")
    return ade20k.load_id2label(ID2LABEL)


def test_grouping_resolves_against_label_list(id2label):
    assert len(id2label) == 150
    resolved, unmatched = ade20k.resolve(id2label)
    assert resolved == ade20k.ADE20K_IDS
    assert unmatched == ade20k.UNMATCHED
    # the ids named in ../shared/data/README.md
    named = {"bed": 7, "cabinet": 10, "table": 15, "plant": 17, "chair": 19, "shelf": 24, "sink": 47,
             "refrigerator": 50, "tv": 89, "microwave": 124}
    for group, i in named.items():
        assert ade20k.ADE20K_IDS[i] == group
    assert {i for i, g in ade20k.ADE20K_IDS.items() if g == "floor"} == {3, 28}
    assert id2label[7] == "bed "  # the original trailing space, handled by stripping


def test_every_paper_name_is_accounted_for(id2label):
    names = {v.strip() for v in id2label.values()}
    for group, members in ade20k.GROUPS.items():
        assert group in DEFAULT_VOCAB.names
        for m in members:
            key = ade20k.SYNONYMS.get(m, m)
            assert (key in names) != (m in ade20k.UNMATCHED), m
    assert set(ade20k.GROUPS) == set(DEFAULT_VOCAB.object_names) | {"floor"}


def test_lookup_table_and_labels_from_probs():
    table = ade20k.lookup_table()
    assert table.shape == (150,) and int(table[3]) == DEFAULT_VOCAB.floor and int(table[0]) == DEFAULT_VOCAB.other
    assert int(table[89]) == DEFAULT_VOCAB.label_of("tv")
    h, w = 40, 50
    logits = torch.full((1, 150, h, w), -10.0)
    logits[0, 0] = 5.0  # wall everywhere
    logits[0, 7, :20, :20] = 10.0  # a bed block (20 %)
    logits[0, 30, 30:, 30:] = 10.0  # armchair (10 x 20 = 10 %)
    logits[0, 19, 30:, 30:] = 10.0  # + chair: each 1/2 — the group sums them
    logits[0, 3, 39, 0] = 10.0  # one floor pixel: 0.05 % < 0.5 % -> dropped
    lab = ade20k.labels_from_probs(logits.softmax(1))
    assert lab.shape == (1, h, w)
    assert int(lab[0, 5, 5]) == DEFAULT_VOCAB.label_of("bed")
    assert int(lab[0, 35, 35]) == DEFAULT_VOCAB.label_of("chair")
    assert int(lab[0, 39, 0]) == DEFAULT_VOCAB.other and int(lab[0, 25, 5]) == DEFAULT_VOCAB.other
    with pytest.raises(ValueError, match="probs"):
        ade20k.labels_from_probs(torch.rand(1, 20, 4, 4))


def test_bridge_zero_copy_and_worlds():
    from perception import bridge

    t = torch.zeros(2, 5, 4)
    t[..., 3] = -1
    a = bridge.to_jax(t)
    assert bridge.shares_memory(t, a)
    t[0, 0, 0] = 7.0  # an in-place torch write shows through: no copy was made
    assert float(a[0, 0, 0]) == 7.0
    back = bridge.from_jax(a)
    assert back.data_ptr() == t.data_ptr()
    ints = bridge.to_jax(torch.arange(6))
    assert str(ints.dtype) == "int32"
    t[0, 0] = torch.tensor([1.0, 2.0, 3.0, 9.0])
    worlds = bridge.to_worlds(t)
    assert worlds.points.shape == (2, 5, 4) and int(worlds.valid_mask().sum()) == 1
    bucketed = bridge.to_worlds(t, bucket=True)
    assert bucketed.points.shape == (2, 256, 4) and int(bucketed.valid_mask().sum()) == 1
    bad = t.clone()
    bad[0, 1, 3] = 42.0
    with pytest.raises(ValueError, match="label"):
        bridge.to_worlds(bad)
    np.testing.assert_array_equal(np.asarray(worlds.points), t.numpy())
