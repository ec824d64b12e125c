"""Tests of the reference side: hierarchy (vs the verified Jasper table of reference §1.4-1.5), RNG (vs published
SplitMix64 values), model format round trip, and official dense forward == our gathered forward."""

import json
import math
import os

import numpy as np
import pytest

from modi_py import hierarchy as H
from modi_py import rng

# ---------------------------------------------------------------------------------------------------------------
# hierarchy
# ---------------------------------------------------------------------------------------------------------------

# reference §1.4 "Jasper result [verified]": pool map in row L = children at level L+1 (coarse -> finer level)
JASPER_TABLE = {
    "entities": [4, 5, 10, 12, 23],
    "parents": [[-1, 0], [-1, 0, 1], [-1, 0, 1, 1, 1, 0, 0], [-1, 0, 1, 1, 3, 1, 5, 0, 0], H.JASPER_PARENTS],
    "pool_rows": [
        {0: [0], 1: [1, 2], 2: [3], 3: [4]},
        {0: [0], 1: [1, 5, 6], 2: [2, 3, 4], 3: [7], 4: [8]},
        {0: [0], 1: [1], 2: [2], 3: [3, 4], 4: [5, 6], 5: [7], 6: [8], 7: [9], 8: [10], 9: [11]},
        {0: [0], 1: [1, 2, 3], 2: [4, 5], 3: [6, 7], 4: [8, 9], 5: [10, 11], 6: [12, 13], 7: [14, 15, 16],
         8: [17, 18, 19], 9: [20], 10: [21], 11: [22]},
    ],
    "feet": [[1], [1], [5, 6], [7, 8], [16, 19]],
}


def _chain(j, p, c, extra=()):
    return [j, p] + ([c] if c is not None else []) + list(extra)


# reference §1.5, finest level
JASPER_NEIGHBOURS_FINE = {
    0: [0, 1, 14, 17, 20], 1: [1, 0, 2, 20], 2: [2, 1, 3], 3: [3, 2, 4, 6, 10], 4: [4, 3, 5], 5: [5, 4],
    6: _chain(6, 3, 7), 7: _chain(7, 6, 8), 8: _chain(8, 7, 9), 9: [9, 8],
    10: _chain(10, 3, 11), 11: _chain(11, 10, 12), 12: _chain(12, 11, 13), 13: [13, 12],
    14: [14, 0, 15, 20], 15: [15, 14, 16], 16: [16, 15, 21], 17: [17, 0, 18, 20], 18: [18, 17, 19],
    19: [19, 18, 22], 20: [20, 0, 1, 14, 17], 21: [21, 16], 22: [22, 19],
}


def test_jasper_hierarchy_matches_verified_table():
    levels = H.build_hierarchy(H.JASPER_PARENTS, H.JASPER_FEET)
    assert len(levels) == 5
    assert [lv.entities for lv in levels] == JASPER_TABLE["entities"]
    assert [lv.skeletal_parents for lv in levels] == JASPER_TABLE["parents"]
    assert [lv.foot_entities for lv in levels] == JASPER_TABLE["feet"]
    assert levels[0].pool is None
    for l in range(1, 5):
        row = JASPER_TABLE["pool_rows"][l - 1]
        assert levels[l].pool == [row[c] for c in range(len(row))], f"pool of level {l}"
        assert len(levels[l].pool) == levels[l - 1].entities
    # level 2: the second fine contact (9) has no coarse parent
    covered = {f for g in levels[2].pool for f in g}
    assert covered == set(range(10)) - {9}
    for lv in levels:
        g = len(lv.skeletal_parents)
        assert lv.global_position_entity == g
        assert lv.contact_entities == [g + 1 + k for k in range(len(lv.foot_entities))]


def test_jasper_neighbours():
    levels = H.build_hierarchy(H.JASPER_PARENTS, H.JASPER_FEET)
    assert levels[0].neighbours == [[0, 1, 2], [1, 0, 2, 3], [2, 0, 1], [3, 1]]
    assert levels[-1].neighbours == [JASPER_NEIGHBOURS_FINE[j] for j in range(23)]
    for lv in levels:  # symmetric, self first, no duplicates
        for j, nb in enumerate(lv.neighbours):
            assert nb[0] == j and len(set(nb)) == len(nb)
            for i in nb:
                assert j in lv.neighbours[i]


def test_feet_order_and_validation():
    a = H.build_hierarchy(H.JASPER_PARENTS, [19, 16])
    b = H.build_hierarchy(H.JASPER_PARENTS, [16, 19])
    assert a == b
    with pytest.raises(ValueError, match=r"parents\[3\] = 5"):
        H.build_hierarchy([-1, 0, 1, 5, 2, 2], [])
    with pytest.raises(ValueError, match="foot entity 30"):
        H.build_hierarchy(H.JASPER_PARENTS, [30])
    with pytest.raises(ValueError, match="parents\\[0\\] must be -1"):
        H.build_hierarchy([0, 0], [])


def test_bandai_hierarchy():
    levels = H.build_hierarchy(H.BANDAI_PARENTS, H.BANDAI_FEET)
    assert len(H.BANDAI_NAMES) == len(H.BANDAI_PARENTS) == 19
    assert [lv.entities for lv in levels] == [4, 5, 10, 12, 22]
    fine = levels[-1]
    assert fine.foot_entities == [15, 18]
    assert fine.contact_entities == [20, 21]
    # finest pooling: spine+chest, neck+head, shoulder+upper arm, lower arm+hand (x2), legs as triples
    assert fine.pool == [[0], [1, 2], [3, 4], [5, 6], [7, 8], [9, 10], [11, 12], [13, 14, 15], [16, 17, 18],
                         [19], [20], [21]]
    assert levels[3].skeletal_parents == [-1, 0, 1, 1, 3, 1, 5, 0, 0]


def test_hierarchy_goldens_up_to_date(golden_dir):
    for tag, names, parents, feet in (("jasper", H.JASPER_NAMES, H.JASPER_PARENTS, H.JASPER_FEET),
                                      ("bandai", H.BANDAI_NAMES, H.BANDAI_PARENTS, H.BANDAI_FEET)):
        with open(os.path.join(golden_dir, f"hierarchy_{tag}.json")) as f:
            assert json.load(f) == H.hierarchy_golden(names, parents, feet), tag


def test_unpool_matrix_rows():
    levels = H.build_hierarchy(H.JASPER_PARENTS, H.JASPER_FEET)
    m = np.array(H.unpool_matrix(levels[2], levels[1].entities))
    assert m.shape == (10, 5)
    assert np.allclose(m[9], 0)  # uncovered contact
    assert np.allclose(m[:9].sum(1), 1)


def test_single_chain_and_star_skeletons():
    # a pure chain of 6 joints pools 5 edges as (2, 3) -> 2 coarse edges + root
    levels = H.build_hierarchy([-1, 0, 1, 2, 3, 4], [5])
    assert levels[-2].skeletal_parents == [-1, 0, 1]
    assert levels[-1].pool[:3] == [[0], [1, 2], [3, 4, 5]]
    # a star (no degree-1 joint): all edges of the root merge into one
    levels = H.build_hierarchy([-1, 0, 0, 0], [])
    assert [lv.skeletal_parents for lv in levels] == [[-1, 0], [-1, 0, 0, 0]]
    assert levels[1].pool == [[0], [1, 2, 3], [4]]


# ---------------------------------------------------------------------------------------------------------------
# rng
# ---------------------------------------------------------------------------------------------------------------

def test_splitmix64_known_values():
    # published SplitMix64 outputs for seed 0 (e.g. the reference C implementation by S. Vigna)
    g = rng.SplitMix64(0)
    assert [g.next_u64() for _ in range(3)] == [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F]


def test_normal_z_box_muller_by_hand():
    g = rng.SplitMix64(42)
    a, b = g.next_u64(), g.next_u64()
    u1 = ((a >> 11) + 1) / 2 ** 53
    u2 = (b >> 11) / 2 ** 53
    n0 = math.sqrt(-2 * math.log(u1)) * math.cos(2 * math.pi * u2)
    z = rng.normal_z(42, 512)
    assert z.dtype == np.float32 and z.shape == (512,)
    assert z[0] == np.float32(n0)
    rows = rng.z_for_seeds(41, 3, 512)
    assert np.array_equal(rows[1], z)
    big = rng.z_for_seeds(0, 64, 512)
    assert abs(big.mean()) < 0.02 and abs(big.std() - 1) < 0.02


def test_rng_golden_up_to_date(golden_dir):
    with open(os.path.join(golden_dir, "rng.json")) as f:
        assert json.load(f) == rng.rng_golden()
