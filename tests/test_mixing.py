"""The sim:real mixer: counts, ratio arithmetic, nesting, disjointness, saved selections, batches."""
from __future__ import annotations

from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.errors import ConfigError
from sim.io.mixing import (REAL, SIM, Item, MixSpec, Selection, holdout_test, mixed_batches, select,
                           sim_count_for_per_real, sim_count_for_share)

REALS = [f"real/{i:04d}.jpg" for i in range(300)]
SIMS = [f"{i:06d}" for i in range(400)]


def test_counts_examples():
    assert MixSpec(real=1000, sim=500).counts() == (1000, 500)
    assert MixSpec(real=1000, sim_share=0.3).counts() == (1000, 429)  # 429 / 1429 = 0.3002
    assert MixSpec(total=1000, sim_share=0.3).counts() == (700, 300)
    assert MixSpec(real=1000, sim_per_real=0.5).counts() == (1000, 500)
    assert MixSpec(real=100).counts() == (100, 0)
    assert MixSpec(total=50, sim_share=1.0).counts() == (0, 50)
    assert MixSpec(real=1000, sim=500).val_counts() == (200, 100)  # 20 % more, same ratio
    assert MixSpec(real=10, sim=5, val_fraction=0.5).val_counts() == (5, 3)  # 2.5 rounds half up


@pytest.mark.parametrize("kw, field", [({"real": 10, "sim": 3, "sim_share": 0.2}, "mix.sim_share"),
                                        ({"sim": 3}, "mix.real"),
                                        ({"real": -1}, "mix.real"),
                                        ({"real": 10, "sim_share": 1.0}, "mix.sim_share"),
                                        ({"real": 10, "sim_share": 1.5}, "mix.sim_share"),
                                        ({"total": 10, "real": 3, "sim_share": 0.5}, "mix.total"),
                                        ({"real": 10, "val_fraction": -0.1}, "mix.val_fraction"),
                                        ({"real": 1.5}, "mix.real")])
def test_bad_specs_one_line(kw, field):
    with pytest.raises(ConfigError) as e:
        MixSpec(**kw, source="cfg.yaml")
    assert e.value.field == field and "\n" not in str(e.value)


def test_from_dict_unknown_field():
    with pytest.raises(ConfigError, match="mix.ratio"):
        MixSpec.from_dict({"real": 10, "ratio": 0.5}, "cfg.yaml")


@given(st.integers(0, 5000), st.fractions(0, Fraction(99, 100), max_denominator=100))
def test_share_is_nearest(n_real, share):
    """The sim count for a share is the integer whose share is closest to the asked one."""
    s = float(share)
    n_sim = sim_count_for_share(n_real, s)
    exact = n_real * share / (1 - share)
    assert abs(n_sim - exact) < 1  # one of the two integers around the exact count
    if n_real == 0:
        assert n_sim == 0
    if n_real + n_sim:
        got = n_sim / (n_real + n_sim)
        for alt in (n_sim - 1, n_sim + 1):
            if alt >= 0 and n_real + alt:
                assert abs(got - s) <= abs(alt / (n_real + alt) - s) + 1e-12


@given(st.integers(0, 5000), st.fractions(0, 20, max_denominator=50))
def test_per_real(n_real, r):
    assert abs(sim_count_for_per_real(n_real, float(r)) - n_real * r) <= Fraction(1, 2)


@given(st.integers(1, 5000), st.fractions(0, 1, max_denominator=100))
def test_total_share(total, share):
    r, s = MixSpec(total=total, sim_share=float(share)).counts()
    assert r + s == total and abs(s - total * share) <= Fraction(1, 2)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), a=st.integers(0, 120), b=st.integers(0, 120),
       sa=st.integers(0, 150), sb=st.integers(0, 150), vf=st.sampled_from([0.0, 0.2, 0.5]))
def test_nested_and_disjoint(seed, a, b, sa, sb, vf):
    """Same seed: the smaller selection is inside the larger one (train and validation, per
    domain); train and validation never overlap; the test hold-out is never drawn from."""
    small = select(MixSpec(real=min(a, b), sim=min(sa, sb), val_fraction=vf), REALS, SIMS, seed=seed, test_count=40)
    big = select(MixSpec(real=max(a, b), sim=max(sa, sb), val_fraction=vf), REALS, SIMS, seed=seed, test_count=40)
    for sel in (small, big):
        tr, va, te = set(sel.train), set(sel.val), set(sel.test)
        assert not tr & va and not tr & te and not va & te
        assert len(tr) == len(sel.train) and all(it.domain == REAL for it in sel.test)
        r, s = sel.spec["real"], sel.spec["sim"]
        assert sel.count("train", REAL) == r and sel.count("train", SIM) == s
        assert (sel.count("val", REAL), sel.count("val", SIM)) == MixSpec(real=r, sim=s, val_fraction=vf).val_counts()
    assert set(small.train) <= set(big.train) and set(small.val) <= set(big.val)
    assert small.test == big.test  # the test set does not depend on the mix
    # the real choice does not depend on the sim amount
    other = select(MixSpec(real=min(a, b), sim=max(sa, sb), val_fraction=vf), REALS, SIMS, seed=seed, test_count=40)
    assert other.keys("train", REAL) == small.keys("train", REAL)


def test_seed_and_listing_order():
    a = select(MixSpec(real=50, sim=20), REALS, SIMS, seed=1)
    b = select(MixSpec(real=50, sim=20), list(reversed(REALS)), SIMS[::-1], seed=1)
    c = select(MixSpec(real=50, sim=20), REALS, SIMS, seed=2)
    assert a.train == b.train and a.val == b.val
    assert set(a.train) != set(c.train)


def test_pool_too_small_and_test_clash():
    with pytest.raises(ConfigError, match="pool has 260"):
        select(MixSpec(real=250), REALS, SIMS, seed=0, test_count=40)  # 250 + 50 val > 260
    with pytest.raises(ConfigError, match="also in the real training pool"):
        select(MixSpec(real=10), REALS, SIMS, seed=0, test=REALS[:5])
    sel = select(MixSpec(real=10), REALS[5:], SIMS, seed=0, test=REALS[:5])
    assert sel.keys("test") == sorted(REALS[:5])


def test_holdout_fixed_by_test_seed():
    t1, rest = holdout_test(REALS, 30, 0)
    t2, _ = holdout_test(REALS[::-1], 30, 0)
    assert t1 == t2 and len(rest) == 270 and not set(t1) & set(rest)


def test_save_load(tmp_path):
    sel = select(MixSpec(real=20, sim_share=0.25), REALS, SIMS, seed=3, test_count=10)
    sel.save(tmp_path)
    back = Selection.load(tmp_path)
    assert (back.train, back.val, back.test) == (sel.train, sel.val, sel.test)
    lines = (tmp_path / "train.txt").read_text().splitlines()
    assert len(lines) == len(sel.train) and lines[0].split("\t")[0] in (REAL, SIM)
    assert sel.count("train", SIM) == 7  # 20 * 0.25 / 0.75 = 6.67


@settings(max_examples=60, deadline=None)
@given(n_real=st.integers(0, 60), n_sim=st.integers(0, 60), batch=st.integers(1, 16), seed=st.integers(0, 99),
       epoch=st.integers(0, 5))
def test_batches_respect_ratio(n_real, n_sim, batch, seed, epoch):
    items = [Item(REAL, f"r{i}") for i in range(n_real)] + [Item(SIM, f"s{i}") for i in range(n_sim)]
    batches = list(mixed_batches(items, batch, seed=seed, epoch=epoch, drop_last=False))
    flat = [i for b in batches for i in b]
    assert sorted(flat) == list(range(len(items)))  # every item once per epoch
    n = len(items)
    if n:
        share = n_sim / n
        seen = 0
        for b in batches:
            k_sim = sum(items[i].domain == SIM for i in b)
            assert abs(k_sim - len(b) * share) <= 1.0 + 1e-9
            seen += len(b)
    assert list(mixed_batches(items, batch, seed=seed, epoch=epoch, drop_last=False)) == batches
    assert all(len(b) == batch for b in mixed_batches(items, batch, seed=seed, epoch=epoch))
