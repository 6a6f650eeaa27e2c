import io

import numpy as np
import pytest
import torch
from torch import nn

from semloc.errors import SemlocInputError
from semloc.geo import enu_to_wgs84, pairwise_haversine
from semloc.training.mining import HardNegativeMiner, compute_descriptors

ORIGIN = (36.72, -4.42)  # Malaga
TNS_M = 25.0


def _map(seed: int = 0):
    """60 database images every 2 m along a 120 m street, 12 queries near it, 2 far away."""
    rng = np.random.default_rng(seed)
    db_east = np.arange(60) * 2.0
    q_east = np.concatenate([rng.uniform(0, 118, 12), [600.0, 900.0]])
    q_north = np.concatenate([rng.uniform(-1.5, 1.5, 12), [0.0, 0.0]])
    db = enu_to_wgs84(db_east, np.zeros(60), *ORIGIN)
    queries = enu_to_wgs84(q_east, q_north, *ORIGIN)
    descriptors = rng.normal(size=(60 + 14, 16)).astype(np.float32)
    return db, queries, descriptors[:60], descriptors[60:]


def _brute_force_sq(query_desc: np.ndarray, db_desc: np.ndarray) -> np.ndarray:
    diff = db_desc.astype(np.float64) - query_desc.astype(np.float64)
    return (diff**2).sum(1)


@pytest.fixture
def setup():
    db, queries, db_desc, q_desc = _map()
    miner = HardNegativeMiner(db, queries, tns_m=TNS_M, n_negatives=10)
    miner.refresh(db_desc, q_desc)
    return miner, db, queries, db_desc, q_desc


def test_far_queries_are_dropped(setup):
    miner = setup[0]
    assert miner.n_dropped == 2
    assert miner.usable_queries.tolist() == list(range(12))
    with pytest.raises(SemlocInputError, match=r"queries \[12\] were dropped"):
        miner.mine([3, 12])


def test_negatives_are_beyond_tns_and_the_hardest(setup):
    miner, db, queries, db_desc, q_desc = setup
    metres = pairwise_haversine(queries, db)
    for t in miner.mine(miner.usable_queries):
        assert len(t.negatives) == 10 and t.negatives.dtype == np.int64
        assert (metres[t.query, t.negatives] > TNS_M).all()
        eligible = np.flatnonzero(metres[t.query] > TNS_M)
        d2 = _brute_force_sq(q_desc[t.query], db_desc[eligible])
        assert t.negatives.tolist() == eligible[np.argsort(d2)[:10]].tolist()  # Eq. 3.5


def test_gps_nearest_positive_is_the_nearest_database_image(setup):
    miner, db, queries = setup[:3]
    nearest = pairwise_haversine(queries, db).argmin(1)
    for t in miner.mine(range(12)):
        assert t.positive == nearest[t.query]  # Eq. 3.2


def test_descriptor_nearest_positive_is_nearest_in_descriptor_space_within_radius():
    db, queries, db_desc, q_desc = _map()
    metres = pairwise_haversine(queries, db)
    # make a db image within the radius, but not the GPS-nearest, the descriptor twin of query 0
    within = np.flatnonzero(metres[0] <= 10.0)
    twin = within[np.argsort(metres[0, within])[-1]]
    q_desc = q_desc.copy()
    q_desc[0] = db_desc[twin]
    miner = HardNegativeMiner(db, queries, TNS_M, positive_mode="descriptor_nearest")
    miner.refresh(db_desc, q_desc)
    tuples = miner.mine(range(12))
    assert tuples[0].positive == twin != metres[0].argmin()
    for t in tuples:
        within = np.flatnonzero(metres[t.query] <= 10.0)
        best = within[np.argmin(_brute_force_sq(q_desc[t.query], db_desc[within]))]
        assert t.positive == best


def test_candidate_pool_keeps_the_previous_hard_negatives():
    db, queries, db_desc, q_desc = _map()
    miner = HardNegativeMiner(db, queries, TNS_M, n_negatives=3, candidate_pool=3, seed=1)
    miner.refresh(db_desc, q_desc)
    d2 = _brute_force_sq(q_desc[0], db_desc)
    previous = np.sort(d2[miner.mine([0])[0].negatives])
    for _ in range(40):
        (t,) = miner.mine([0])
        assert t.negatives.tolist() == miner.previous_negatives(0).tolist()
        current = np.sort(d2[t.negatives])
        assert (current <= previous + 1e-6).all()  # never easier: the previous ones compete
        previous = current
    eligible = np.flatnonzero(pairwise_haversine(queries[:1], db)[0] > TNS_M)
    assert set(t.negatives) == set(eligible[np.argsort(d2[eligible])[:3]])  # converged


def test_cache_and_refresh_bookkeeping():
    db, queries, db_desc, q_desc = _map()
    miner = HardNegativeMiner(db, queries, TNS_M)
    assert miner.needs_refresh()
    with pytest.raises(SemlocInputError, match="cache is empty"):
        miner.mine([0])
    with pytest.raises(SemlocInputError, match=r"expected \(60, D\)"):
        miner.refresh(db_desc[:5], q_desc)
    miner.refresh(torch.from_numpy(db_desc), q_desc)
    assert miner.n_refreshes == 1 and not miner.needs_refresh(cache_refresh=5)
    miner.mine(range(5))
    assert miner.queries_since_refresh == 5 and miner.needs_refresh(cache_refresh=5)
    assert not miner.needs_refresh(queries_since_refresh=4, cache_refresh=5)
    miner.refresh(db_desc, q_desc)
    assert miner.n_refreshes == 2 and miner.queries_since_refresh == 0


def test_configuration_errors():
    db, queries = _map()[:2]
    with pytest.raises(SemlocInputError, match="positive_radius_m <= tns_m"):
        HardNegativeMiner(db, queries, tns_m=5.0, positive_radius_m=10.0)
    with pytest.raises(SemlocInputError, match="positive_mode"):
        HardNegativeMiner(db, queries, positive_mode="hardest")
    with pytest.raises(SemlocInputError, match="candidate_pool >= n_negatives"):
        HardNegativeMiner(db, queries, candidate_pool=5)


def test_a_float16_cache_halves_the_memory_and_mines_the_float16_vectors_hardest(monkeypatch):
    """Distances of a float16 cache are float32 distances of the stored halves, computed a
    bounded number of rows at a time (2 here, to cross chunk boundaries)."""
    import semloc.training.mining as mining

    monkeypatch.setattr(mining, "DISTANCE_ROWS", 2)
    db, queries, db_desc, q_desc = _map()
    full = HardNegativeMiner(db, queries, tns_m=TNS_M, n_negatives=10)
    half = HardNegativeMiner(db, queries, tns_m=TNS_M, n_negatives=10, cache_dtype="float16")
    for miner in (full, half):
        miner.refresh(db_desc, q_desc)
    assert half.cache_bytes * 2 == full.cache_bytes == (60 + 14) * 16 * 4
    metres = pairwise_haversine(queries, db)
    db16, q16 = db_desc.astype(np.float16), q_desc.astype(np.float16)
    same = 0
    for a, b in zip(full.mine(full.usable_queries), half.mine(half.usable_queries), strict=True):
        eligible = np.flatnonzero(metres[b.query] > TNS_M)
        d2 = _brute_force_sq(q16[b.query], db16[eligible])
        assert b.negatives.tolist() == eligible[np.argsort(d2)[:10]].tolist()
        same += set(a.negatives.tolist()) == set(b.negatives.tolist())
    assert same >= 10  # of 12 queries: float16 rounding rarely changes the hardest ten
    with pytest.raises(SemlocInputError, match="cache_dtype 'int8'"):
        HardNegativeMiner(db, queries, cache_dtype="int8")


def test_cached_losses_are_eq_3_4_on_the_cached_descriptors(setup):
    from semloc.training.losses import triplet_ranking_loss

    miner, _, _, db_desc, q_desc = setup
    tuples = miner.mine(miner.usable_queries)
    for margin in (0.1, 50.0):  # some tuples easy, then none
        cached = miner.cached_losses(tuples, margin)
        for t, loss in zip(tuples, cached, strict=True):
            q, p = torch.from_numpy(q_desc[[t.query]]), torch.from_numpy(db_desc[[t.positive]])
            n = torch.from_numpy(db_desc[t.negatives])[None]
            expected = triplet_ranking_loss(q, p, n, margin, reduction="sum")
            assert loss == pytest.approx(float(expected), rel=1e-4, abs=1e-4)
    assert (miner.cached_losses(tuples, 50.0) > 0).all()


def test_state_dict_round_trip_resumes_with_identical_negatives():
    db, queries, db_desc, q_desc = _map()
    kwargs = dict(tns_m=TNS_M, n_negatives=4, candidate_pool=8, seed=7)
    original = HardNegativeMiner(db, queries, **kwargs)
    original.refresh(db_desc, q_desc)
    original.mine(range(12))
    buffer = io.BytesIO()
    torch.save(original.state_dict(), buffer)
    buffer.seek(0)
    resumed = HardNegativeMiner(db, queries, **kwargs)
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    assert resumed.n_refreshes == 1 and resumed.queries_since_refresh == 12
    for _ in range(3):
        a, b = original.mine(range(12)), resumed.mine(range(12))
        assert [(t.positive, t.negatives.tolist()) for t in a] == [
            (t.positive, t.negatives.tolist()) for t in b
        ]
    other = HardNegativeMiner(db, queries, **dict(kwargs, tns_m=30.0))
    with pytest.raises(SemlocInputError, match="differs in tns_m"):
        other.load_state_dict(original.state_dict())


def test_compute_descriptors_uses_eval_mode_and_restores_it():
    model = nn.Sequential(nn.Flatten(), nn.Dropout(0.9), nn.Linear(12, 4)).train()
    images = torch.rand(5, 3, 2, 2)
    batches = [(images[:3], "labels"), (images[3:], "labels")]
    out = compute_descriptors(model, batches)
    assert model.training and all(m.training for m in model)
    with torch.no_grad():
        torch.testing.assert_close(out, model.eval()(images))
    assert not out.requires_grad and out.dtype == torch.float32


def test_ddp_ranks_hand_each_other_their_new_negatives():
    """Two ranks' miners: what one mined joins the other's candidates for those queries."""
    db, queries, db_desc, q_desc = _map()
    ranks = [HardNegativeMiner(db, queries, TNS_M, n_negatives=3, candidate_pool=3, seed=1)]
    ranks.append(HardNegativeMiner(db, queries, TNS_M, n_negatives=3, candidate_pool=3, seed=1))
    for miner in ranks:
        miner.refresh(db_desc, q_desc)
    for _ in range(20):  # rank 0 converges on query 0's hardest negatives
        (hardest,) = ranks[0].mine([0])
    new = ranks[0].take_new_negatives()
    assert list(new) == [0] and ranks[0].take_new_negatives() == {}  # handed over once
    ranks[1].adopt_negatives(new)
    assert ranks[1].previous_negatives(0).tolist() == hardest.negatives.tolist()
    d2 = _brute_force_sq(q_desc[0], db_desc)
    (t,) = ranks[1].mine([0])  # its own random pool of 3, plus rank 0's
    assert np.sort(d2[t.negatives]).tolist() == np.sort(d2[hardest.negatives]).tolist()
